# PostgreSQL in the cluster for the history: one StatefulSet with its own volume. Its password is
# the Secret swarmtrack-history, key postgres-password (see components/api-replicas). For a
# server you already run and back up, use overlays/postgres-external instead.
apiVersion: v1
kind: Service
metadata:
  name: postgres
spec:
  selector: { app.kubernetes.io/name: postgres }
  ports:
    - { name: postgres, port: 5432, targetPort: 5432 }
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: postgres
spec:
  serviceName: postgres
  replicas: 1
  selector:
    matchLabels: { app.kubernetes.io/name: postgres }
  template:
    metadata:
      labels: { app.kubernetes.io/name: postgres }
    spec:
      containers:
        - name: postgres
          image: postgres:15
          ports:
            - { name: postgres, containerPort: 5432 }
          env:
            - { name: POSTGRES_USER, value: swarmtrack }
            - { name: POSTGRES_DB, value: swarmtrack }
            - { name: PGDATA, value: /var/lib/postgresql/data/pgdata }
            - name: POSTGRES_PASSWORD
              valueFrom:
                secretKeyRef: { name: swarmtrack-history, key: postgres-password }
          readinessProbe:
            exec: { command: [pg_isready, -U, swarmtrack, -d, swarmtrack] }
            periodSeconds: 5
          livenessProbe:
            exec: { command: [pg_isready, -U, swarmtrack, -d, swarmtrack] }
            initialDelaySeconds: 30
            periodSeconds: 10
          resources:
            requests: { cpu: 500m, memory: 1Gi }
            limits: { memory: 4Gi }
          volumeMounts:
            - { name: data, mountPath: /var/lib/postgresql/data }
  volumeClaimTemplates:
    - metadata:
        name: data
      spec:
        accessModes: [ReadWriteOnce]
        # A day at 30 drones and 25 Hz is about 25 GB with its indexes (docs/history-postgresql.md).
        resources:
          requests: { storage: 100Gi }
