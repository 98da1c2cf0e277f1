# CPU only, the history on a PostgreSQL StatefulSet in the cluster, two API replicas.
#   kubectl -n swarmtrack create secret generic swarmtrack-history --from-literal=db-url=... --from-literal=postgres-password=...
#   kubectl kustomize deploy/k8s/overlays/postgres | kubectl apply -f -
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: swarmtrack
resources:
  - ../../base
  - postgres.yaml
components:
  - ../../components/api-replicas
images:
  - { name: swarmtrack-camera, newName: registry.example.com/swarmtrack-camera, newTag: "0.1.0" }
  - { name: swarmtrack-detector, newName: registry.example.com/swarmtrack-detector, newTag: "0.1.0" }
  - { name: swarmtrack-triangulator, newName: registry.example.com/swarmtrack-triangulator, newTag: "0.1.0" }
  - { name: swarmtrack-tracker, newName: registry.example.com/swarmtrack-tracker, newTag: "0.1.0" }
  - { name: swarmtrack-api, newName: registry.example.com/swarmtrack-api, newTag: "0.1.0" }
