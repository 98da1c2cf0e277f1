# The fusion: every rig's points into one world track set, published as the rig "world"
# (the API serves it: ?rig=world). One instance owns the world identities.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: fusion
spec:
  replicas: 1
  strategy: { type: Recreate }
  selector:
    matchLabels: { app.kubernetes.io/name: fusion }
  template:
    metadata:
      labels: { app.kubernetes.io/name: fusion }
    spec:
      containers:
        - name: fusion
          image: swarmtrack-fusion
          env:
            - { name: SWARMTRACK_FUSION_BUS__CONNECT, value: '["tcp/router:7447"]' }
            - { name: SWARMTRACK_FUSION_BUS__ALLOW_REMOTE, value: "true" }
            - { name: SWARMTRACK_FUSION_BUS__CONNECT_TIMEOUT_MS, value: "-1" }
            - { name: SWARMTRACK_FUSION_BUS__LEASE_MS, value: "1000" }
            - { name: SWARMTRACK_FUSION_BUS__KEEP_ALIVE, value: "4" }
            - { name: SWARMTRACK_FUSION_BUS__RETRY, value: '{"period_init_ms": 200, "period_max_ms": 1000, "period_increase_factor": 1.5}' }
            - { name: SWARMTRACK_WATCHDOG_S, value: "30" }   # a wedged loop exits; the kubelet restarts it
            - { name: SWARMTRACK_FUSION_RIGS, value: '["rig0", "rig1"]' }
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
