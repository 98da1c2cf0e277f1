# CPU only, the history on a PostgreSQL server of yours (its DSN in the Secret swarmtrack-history,
# key db-url), two API replicas.
#   kubectl -n swarmtrack create secret generic swarmtrack-history --from-literal=db-url='postgresql://user:pw@db.example:5432/swarmtrack'
#   kubectl kustomize deploy/k8s/overlays/postgres-external | kubectl apply -f -
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: swarmtrack
resources:
  - ../../base
components:
  - ../../components/api-replicas
images:
  - { name: swarmtrack-camera, newName: registry.example.com/swarmtrack-camera, newTag: "0.1.0" }
  - { name: swarmtrack-detector, newName: registry.example.com/swarmtrack-detector, newTag: "0.1.0" }
  - { name: swarmtrack-triangulator, newName: registry.example.com/swarmtrack-triangulator, newTag: "0.1.0" }
  - { name: swarmtrack-tracker, newName: registry.example.com/swarmtrack-tracker, newTag: "0.1.0" }
  - { name: swarmtrack-api, newName: registry.example.com/swarmtrack-api, newTag: "0.1.0" }
