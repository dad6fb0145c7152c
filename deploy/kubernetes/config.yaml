# Settings every Huginn pod reads; secrets are in secret.example.yaml.
apiVersion: v1
kind: ConfigMap
metadata:
  name: huginn-config
  labels: {app.kubernetes.io/part-of: huginn}
data:
  HUGINN_REDIS_URL: redis://redis:6379
  HUGINN_COORDINATOR: http://huginn-coordinator:50051
  HUGINN_LEASE_SECONDS: "60"
  HUGINN_MAX_ATTEMPTS: "5"
  HUGINN_LOG: info
