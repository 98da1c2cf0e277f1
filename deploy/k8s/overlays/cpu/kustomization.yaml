# CPU only: every stage, the detectors on onnxruntime (CPU).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: swarmtrack
resources:
  - ../../base
images:
  - { name: swarmtrack-camera, newName: registry.example.com/swarmtrack-camera, newTag: "0.1.0" }
  - { name: swarmtrack-detector, newName: registry.example.com/swarmtrack-detector, newTag: "0.1.0" }
  - { name: swarmtrack-triangulator, newName: registry.example.com/swarmtrack-triangulator, newTag: "0.1.0" }
  - { name: swarmtrack-tracker, newName: registry.example.com/swarmtrack-tracker, newTag: "0.1.0" }
  - { name: swarmtrack-api, newName: registry.example.com/swarmtrack-api, newTag: "0.1.0" }
