# Copy, fill in and apply before the rest (kubectl apply -f secret.yaml). Tokens: at least
# 16 characters each, e.g. `openssl rand -hex 24`.
apiVersion: v1
kind: Secret
metadata:
  name: huginn-secrets
  labels: {app.kubernetes.io/part-of: huginn}
type: Opaque
stringData:
  HUGINN_DATABASE_URL: postgres://huginn:CHANGE-ME@postgres:5432/huginn
  HUGINN_CLIENT_TOKEN: CHANGE-ME-client-token-0123456789
  HUGINN_WORKER_TOKEN: CHANGE-ME-worker-token-0123456789
