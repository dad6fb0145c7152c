# kubectl apply -k deploy/kubernetes (after creating the Secret from secret.example.yaml).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - config.yaml
  - coordinator.yaml
  - worker.yaml
  - keda-scaledobject.yaml
