# The API: HTTP on 8000 inside the cluster (a key is required beyond loopback: the Secret
# swarmtrack-api, key api-key, 16+ characters: kubectl create secret generic swarmtrack-api
# --from-literal=api-key=$(openssl rand -hex 16)). Probes: /live and /ready, which need no key.
apiVersion: v1
kind: Service
metadata:
  name: api
spec:
  selector: { app.kubernetes.io/name: api }
  ports:
    - { name: http, port: 8000, targetPort: 8000 }
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: api
spec:
  replicas: 1
  strategy: { type: Recreate }   # one writer of the SQLite history
  selector:
    matchLabels: { app.kubernetes.io/name: api }
  template:
    metadata:
      labels: { app.kubernetes.io/name: api }
    spec:
      containers:
        - name: api
          image: swarmtrack-api
          ports:
            - { name: http, containerPort: 8000 }
          env:
            - { name: SWARMTRACK_API_BUS__CONNECT, value: '["tcp/router:7447"]' }
            - { name: SWARMTRACK_API_BUS__ALLOW_REMOTE, value: "true" }
            - { name: SWARMTRACK_API_BUS__CONNECT_TIMEOUT_MS, value: "-1" }
            - { name: SWARMTRACK_API_BUS__LEASE_MS, value: "1000" }
            - { name: SWARMTRACK_API_BUS__KEEP_ALIVE, value: "4" }
            - { name: SWARMTRACK_API_BUS__RETRY, value: '{"period_init_ms": 200, "period_max_ms": 1000, "period_increase_factor": 1.5}' }
            - { name: SWARMTRACK_API_HOST, value: 0.0.0.0 }
            - { name: SWARMTRACK_API_PORT, value: "8000" }
            - { name: SWARMTRACK_API_DB_PATH, value: /data/history.sqlite3 }
            - name: SWARMTRACK_API_API_KEY
              valueFrom:
                secretKeyRef: { name: swarmtrack-api, key: api-key }
          livenessProbe:
            httpGet: { path: /live, port: http }
            initialDelaySeconds: 20
            periodSeconds: 10
          readinessProbe:
            httpGet: { path: /ready, port: http }
            periodSeconds: 5
          resources:
            requests: { cpu: 250m, memory: 256Mi }
            limits: { memory: 1Gi }
          volumeMounts:
            - { name: history, mountPath: /data }
      volumes:
        - name: history
          persistentVolumeClaim: { claimName: history }
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: history
spec:
  accessModes: [ReadWriteOnce]
  resources:
    requests: { storage: 10Gi }
