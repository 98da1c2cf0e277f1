# swarmtrack on Kubernetes: the zenoh router (StatefulSet + Services) and one Deployment per stage.
#   kubectl kustomize deploy/k8s/overlays/cpu | kubectl apply -f -    # CPU only
#   kubectl kustomize deploy/k8s/overlays/gpu | kubectl apply -f -    # detectors on NVIDIA GPUs
# Images are built from deploy/Dockerfile (SERVICE=<stage>; the GPU detector with
# ONNXRUNTIME=onnxruntime-gpu); overlays set their registry and tag under `images:`.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
labels:
  - pairs: { app.kubernetes.io/part-of: swarmtrack }
    includeSelectors: false
resources:
  - router.yaml
  - camera.yaml
  - detector.yaml
  - detector-hpa.yaml
  - triangulator.yaml
  - tracker.yaml
  - api.yaml
