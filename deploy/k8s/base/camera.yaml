# The stereo rig (the simulator by default): one per rig.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: camera
spec:
  replicas: 1
  selector:
    matchLabels: { app.kubernetes.io/name: camera }
  template:
    metadata:
      labels: { app.kubernetes.io/name: camera }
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
