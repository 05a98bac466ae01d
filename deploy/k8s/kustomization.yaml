# `kubectl apply -k deploy/k8s` (after building and pushing the repository's Dockerfile as
# openego-platform:latest, and creating the Secret openego-postgres: see docs/scale_out.md).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: openego
resources:
  - openego.yaml
generatorOptions:
  # K8sRunLauncher names the ConfigMap `dagster-instance`: no hash suffix.
  disableNameSuffixHash: true
configMapGenerator:
  - name: dagster-instance
    files:
      - dagster.yaml
      - workspace.yaml
