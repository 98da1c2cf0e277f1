# The base's stages are rig0's: their own selector label, and the camera on the two-rig scenario.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: camera
spec:
  selector:
    matchLabels: { swarmtrack.io/rig: rig0 }
  template:
    metadata:
      labels: { swarmtrack.io/rig: rig0 }
    spec:
      containers:
        - name: camera
          env:
            - { name: SWARMTRACK_CAMERA_SCENARIO, value: crisscross_2rigs }
            - { name: SWARMTRACK_CAMERA_SCENARIO_RIG, value: rig0 }
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: detector
spec:
  selector:
    matchLabels: { swarmtrack.io/rig: rig0 }
  template:
    metadata:
      labels: { swarmtrack.io/rig: rig0 }
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: triangulator
spec:
  selector:
    matchLabels: { swarmtrack.io/rig: rig0 }
  template:
    metadata:
      labels: { swarmtrack.io/rig: rig0 }
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: tracker
spec:
  selector:
    matchLabels: { swarmtrack.io/rig: rig0 }
  template:
    metadata:
      labels: { swarmtrack.io/rig: rig0 }
