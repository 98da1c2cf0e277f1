# Several API replicas on one PostgreSQL history instead of one API with a SQLite volume. Each
# replica subscribes to the bus and serves current tracks itself; every replica writes every
# state and the database keeps one copy (idempotent on rig, track, seq), so a replica that dies
# leaves nothing to hand over (docs/history-postgresql.md). The DSN comes from the Secret
# swarmtrack-history, key db-url:
#   kubectl -n swarmtrack create secret generic swarmtrack-history \
#     --from-literal=db-url='postgresql://swarmtrack:PASSWORD@postgres:5432/swarmtrack' \
#     --from-literal=postgres-password='PASSWORD'    # the second only for overlays/postgres
apiVersion: kustomize.config.k8s.io/v1alpha1
kind: Component
resources:
  - api-pdb.yaml
patches:
  - path: api-replicas.yaml
  - patch: |-
      $patch: delete
      apiVersion: v1
      kind: PersistentVolumeClaim
      metadata:
        name: history
