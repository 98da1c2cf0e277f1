apiVersion: apps/v1
kind: Deployment
metadata:
  name: api
spec:
  replicas: 2
  strategy:
    type: RollingUpdate   # replicas share the server: one may be replaced while the other serves
    rollingUpdate: { maxUnavailable: 0, maxSurge: 1 }
  template:
    spec:
      containers:
        - name: api
          env:
            - { name: SWARMTRACK_API_DB_PATH, $patch: delete }
            - name: SWARMTRACK_API_DB_URL
              valueFrom:
                secretKeyRef: { name: swarmtrack-history, key: db-url }
          volumeMounts:
            - { mountPath: /data, $patch: delete }
      volumes:
        - { name: history, $patch: delete }
