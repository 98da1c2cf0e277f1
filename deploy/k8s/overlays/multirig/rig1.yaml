# rig1's stages (rig0's are the base's): camera, detectors, triangulator, tracker, each under
# SWARMTRACK_*_RIG_ID=rig1 and its own selector label. A third rig: copy this file with rig2.
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: camera-rig1
spec:
  replicas: 1
  selector:
    matchLabels: { app.kubernetes.io/name: camera, swarmtrack.io/rig: rig1 }
  template:
    metadata:
      labels: { app.kubernetes.io/name: camera, swarmtrack.io/rig: rig1 }
    spec:
      containers:
        - name: camera
          image: swarmtrack-camera
          env:
            - { name: SWARMTRACK_CAMERA_BUS__CONNECT, value: '["tcp/router:7447"]' }
            - { name: SWARMTRACK_CAMERA_BUS__ALLOW_REMOTE, value: "true" }
            - { name: SWARMTRACK_CAMERA_BUS__CONNECT_TIMEOUT_MS, value: "-1" }
            - { name: SWARMTRACK_CAMERA_BUS__LEASE_MS, value: "1000" }
            - { name: SWARMTRACK_CAMERA_BUS__KEEP_ALIVE, value: "4" }
            - { name: SWARMTRACK_CAMERA_BUS__RETRY, value: '{"period_init_ms": 200, "period_max_ms": 1000, "period_increase_factor": 1.5}' }
            - { name: SWARMTRACK_WATCHDOG_S, value: "30" }   # a wedged loop exits; the kubelet restarts it
            - { name: SWARMTRACK_CAMERA_ENCODING, value: jpeg }   # frames cross pods over TCP
            - { name: SWARMTRACK_CAMERA_SEQ_ORIGIN, value: clock }   # restarts never reuse a seq
            - { name: SWARMTRACK_CAMERA_SCENARIO, value: crisscross_2rigs }
            - { name: SWARMTRACK_CAMERA_SCENARIO_RIG, value: rig1 }
          # The work loop touches /tmp/heartbeat (SWARMTRACK_HEARTBEAT_FILE in the image).
          livenessProbe:
            exec: { command: [python, -m, swarmtrack_shared.healthcheck, /tmp/heartbeat, "15"] }
            initialDelaySeconds: 30
            periodSeconds: 10
            failureThreshold: 3
          readinessProbe:
            exec: { command: [python, -m, swarmtrack_shared.healthcheck, /tmp/heartbeat, "5"] }
            periodSeconds: 5
          resources:
            requests: { cpu: 500m, memory: 256Mi }
            limits: { memory: 1Gi }
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: detector-rig1
spec:
  replicas: 1
  selector:
    matchLabels: { app.kubernetes.io/name: detector, swarmtrack.io/rig: rig1 }
  template:
    metadata:
      labels: { app.kubernetes.io/name: detector, swarmtrack.io/rig: rig1 }
    spec:
      containers:
        - name: detector
          image: swarmtrack-detector
          env:
            - { name: SWARMTRACK_DETECTOR_BUS__CONNECT, value: '["tcp/router:7447"]' }
            - { name: SWARMTRACK_DETECTOR_BUS__ALLOW_REMOTE, value: "true" }
            - { name: SWARMTRACK_DETECTOR_BUS__CONNECT_TIMEOUT_MS, value: "-1" }
            - { name: SWARMTRACK_DETECTOR_BUS__LEASE_MS, value: "1000" }
            - { name: SWARMTRACK_DETECTOR_BUS__KEEP_ALIVE, value: "4" }
            - { name: SWARMTRACK_DETECTOR_BUS__RETRY, value: '{"period_init_ms": 200, "period_max_ms": 1000, "period_increase_factor": 1.5}' }
            - { name: SWARMTRACK_WATCHDOG_S, value: "30" }   # a wedged loop exits; the kubelet restarts it
            - { name: SWARMTRACK_DETECTOR_RIG_ID, value: rig1 }
          # The work loop touches /tmp/heartbeat (SWARMTRACK_HEARTBEAT_FILE in the image).
          livenessProbe:
            exec: { command: [python, -m, swarmtrack_shared.healthcheck, /tmp/heartbeat, "15"] }
            initialDelaySeconds: 30
            periodSeconds: 10
            failureThreshold: 3
          readinessProbe:
            exec: { command: [python, -m, swarmtrack_shared.healthcheck, /tmp/heartbeat, "5"] }
            periodSeconds: 5
          resources:
            requests: { cpu: 1000m, memory: 512Mi }
            limits: { memory: 2Gi }
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: triangulator-rig1
spec:
  replicas: 1
  selector:
    matchLabels: { app.kubernetes.io/name: triangulator, swarmtrack.io/rig: rig1 }
  template:
    metadata:
      labels: { app.kubernetes.io/name: triangulator, swarmtrack.io/rig: rig1 }
    spec:
      containers:
        - name: triangulator
          image: swarmtrack-triangulator
          env:
            - { name: SWARMTRACK_TRIANGULATOR_BUS__CONNECT, value: '["tcp/router:7447"]' }
            - { name: SWARMTRACK_TRIANGULATOR_BUS__ALLOW_REMOTE, value: "true" }
            - { name: SWARMTRACK_TRIANGULATOR_BUS__CONNECT_TIMEOUT_MS, value: "-1" }
            - { name: SWARMTRACK_TRIANGULATOR_BUS__LEASE_MS, value: "1000" }
            - { name: SWARMTRACK_TRIANGULATOR_BUS__KEEP_ALIVE, value: "4" }
            - { name: SWARMTRACK_TRIANGULATOR_BUS__RETRY, value: '{"period_init_ms": 200, "period_max_ms": 1000, "period_increase_factor": 1.5}' }
            - { name: SWARMTRACK_WATCHDOG_S, value: "30" }   # a wedged loop exits; the kubelet restarts it
            - { name: SWARMTRACK_TRIANGULATOR_RIG_ID, value: rig1 }
          # The work loop touches /tmp/heartbeat (SWARMTRACK_HEARTBEAT_FILE in the image).
          livenessProbe:
            exec: { command: [python, -m, swarmtrack_shared.healthcheck, /tmp/heartbeat, "15"] }
            initialDelaySeconds: 30
            periodSeconds: 10
            failureThreshold: 3
          readinessProbe:
            exec: { command: [python, -m, swarmtrack_shared.healthcheck, /tmp/heartbeat, "5"] }
            periodSeconds: 5
          resources:
            requests: { cpu: 250m, memory: 256Mi }
            limits: { memory: 1Gi }
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: tracker-rig1
spec:
  replicas: 1
  strategy: { type: Recreate }   # one tracker owns the id ledger: never two at once
  selector:
    matchLabels: { app.kubernetes.io/name: tracker, swarmtrack.io/rig: rig1 }
  template:
    metadata:
      labels: { app.kubernetes.io/name: tracker, swarmtrack.io/rig: rig1 }
    spec:
      containers:
        - name: tracker
          image: swarmtrack-tracker
          env:
            - { name: SWARMTRACK_TRACKER_BUS__CONNECT, value: '["tcp/router:7447"]' }
            - { name: SWARMTRACK_TRACKER_BUS__ALLOW_REMOTE, value: "true" }
            - { name: SWARMTRACK_TRACKER_BUS__CONNECT_TIMEOUT_MS, value: "-1" }
            - { name: SWARMTRACK_TRACKER_BUS__LEASE_MS, value: "1000" }
            - { name: SWARMTRACK_TRACKER_BUS__KEEP_ALIVE, value: "4" }
            - { name: SWARMTRACK_TRACKER_BUS__RETRY, value: '{"period_init_ms": 200, "period_max_ms": 1000, "period_increase_factor": 1.5}' }
            - { name: SWARMTRACK_WATCHDOG_S, value: "30" }   # a wedged loop exits; the kubelet restarts it
            - { name: SWARMTRACK_TRACKER_RIG_ID, value: rig1 }
            - { name: SWARMTRACK_TRACKER_STATE_DIR, value: /data }   # the id ledger
          # The work loop touches /tmp/heartbeat (SWARMTRACK_HEARTBEAT_FILE in the image).
          livenessProbe:
            exec: { command: [python, -m, swarmtrack_shared.healthcheck, /tmp/heartbeat, "15"] }
            initialDelaySeconds: 30
            periodSeconds: 10
            failureThreshold: 3
          readinessProbe:
            exec: { command: [python, -m, swarmtrack_shared.healthcheck, /tmp/heartbeat, "5"] }
            periodSeconds: 5
          resources:
            requests: { cpu: 250m, memory: 256Mi }
            limits: { memory: 1Gi }
          volumeMounts:
            - { name: state, mountPath: /data }
      volumes:
        - name: state
          persistentVolumeClaim: { claimName: tracker-state-rig1 }
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: tracker-state-rig1
spec:
  accessModes: [ReadWriteOnce]
  resources:
    requests: { storage: 64Mi }
---
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: detector-rig1
spec:
  scaleTargetRef: { apiVersion: apps/v1, kind: Deployment, name: detector-rig1 }
  minReplicas: 1
  maxReplicas: 8
  metrics:
    - type: Resource
      resource:
        name: cpu
        target: { type: Utilization, averageUtilization: 70 }
  behavior:
    scaleDown:
      stabilizationWindowSeconds: 120   # workers leaving hand back their frames; do not flap
