# Two rigs on one swarm (CPU only): the base's stages are rig0's, rig1.yaml adds rig1's, fusion.yaml
# the world view. Each rig's stages carry the label swarmtrack.io/rig; pin a rig's camera to the
# node its cameras are wired to with a nodeSelector (a patch of your own).
#   kubectl kustomize deploy/k8s/overlays/multirig | kubectl apply -f -
# Simulated rigs (the default: crisscross_2rigs) must agree on the scenario's t = 0: give both
# cameras one epoch, a little ahead, e.g.
#   kubectl -n swarmtrack set env deployment/camera deployment/camera-rig1 \
#     SWARMTRACK_CAMERA_FRAME_CLOCK_EPOCH_S=$(( $(date +%s) + 60 ))
# (real cameras stamp frames with their own synchronised clocks and need none).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: swarmtrack
resources:
  - ../../base
  - rig1.yaml
  - fusion.yaml
patches:
  - path: rig0.yaml
images:
  - { name: swarmtrack-camera, newName: registry.example.com/swarmtrack-camera, newTag: "0.1.0" }
  - { name: swarmtrack-detector, newName: registry.example.com/swarmtrack-detector, newTag: "0.1.0" }
  - { name: swarmtrack-triangulator, newName: registry.example.com/swarmtrack-triangulator, newTag: "0.1.0" }
  - { name: swarmtrack-tracker, newName: registry.example.com/swarmtrack-tracker, newTag: "0.1.0" }
  - { name: swarmtrack-fusion, newName: registry.example.com/swarmtrack-fusion, newTag: "0.1.0" }
  - { name: swarmtrack-api, newName: registry.example.com/swarmtrack-api, newTag: "0.1.0" }
