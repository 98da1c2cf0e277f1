# Detectors on NVIDIA GPUs: the detector image built with ONNXRUNTIME=onnxruntime-gpu, one GPU each
# (the NVIDIA device plugin provides nvidia.com/gpu); the HPA scales on GPU pods' CPU as well.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: swarmtrack
resources:
  - ../cpu
images:
  - { name: registry.example.com/swarmtrack-detector, newName: registry.example.com/swarmtrack-detector-gpu,
      newTag: "0.1.0" }
patches:
  - target: { kind: Deployment, name: detector }
    patch: |-
      - op: add
        path: /spec/template/spec/containers/0/resources/limits/nvidia.com~1gpu
        value: 1
      - op: add
        path: /spec/template/spec/containers/0/env/-
        value: { name: SWARMTRACK_DETECTOR_BACKEND, value: '{"type": "onnx", "execution_provider": "cuda"}' }
      - op: add
        path: /spec/template/spec/tolerations
        value: [{ key: nvidia.com/gpu, operator: Exists, effect: NoSchedule }]
  - target: { kind: HorizontalPodAutoscaler, name: detector }
    patch: |-
      - op: replace
        path: /spec/maxReplicas
        value: 4   # one GPU per detector
