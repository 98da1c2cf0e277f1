# The zenoh router: every stage connects to tcp/router:7447 (an explicit endpoint; multicast and
# gossip-free discovery are off). The lease and keep-alive are the ones ZENOH.md measured between
# hosts: a lost pod is seen in about 1 s instead of 10.
apiVersion: v1
kind: Service
metadata:
  name: router
spec:
  selector: { app.kubernetes.io/name: router }
  ports:
    - { name: zenoh, port: 7447, targetPort: 7447 }
---
apiVersion: v1
kind: Service
metadata:
  name: router-peers   # governs the StatefulSet's stable pod names (router-0.router-peers)
spec:
  clusterIP: None
  selector: { app.kubernetes.io/name: router }
  ports:
    - { name: zenoh, port: 7447 }
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: router
spec:
  serviceName: router-peers
  replicas: 1
  selector:
    matchLabels: { app.kubernetes.io/name: router }
  template:
    metadata:
      labels: { app.kubernetes.io/name: router }
    spec:
      containers:
        - name: router
          image: eclipse/zenoh:1.10.2   # the same zenoh as the Python package
          args:
            - -l
            - tcp/0.0.0.0:7447
            - --no-multicast-scouting
            - --rest-http-port
            - "8000"
            - --cfg=transport/link/tx/lease:1000
            - --cfg=transport/link/tx/keep_alive:4
          ports:
            - { name: zenoh, containerPort: 7447 }
          readinessProbe:
            httpGet: { path: /@/local/router, port: 8000 }
            periodSeconds: 5
          livenessProbe:
            tcpSocket: { port: 7447 }
            periodSeconds: 10
            failureThreshold: 3
          resources:
            requests: { cpu: 250m, memory: 128Mi }
            limits: { memory: 512Mi }
