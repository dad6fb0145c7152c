# The coordinator: stateless, so more than one replica is fine (they share Redis and Postgres).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: huginn-coordinator
  labels: {app.kubernetes.io/name: huginn-coordinator, app.kubernetes.io/part-of: huginn}
spec:
  replicas: 2
  selector:
    matchLabels: {app.kubernetes.io/name: huginn-coordinator}
  template:
    metadata:
      labels: {app.kubernetes.io/name: huginn-coordinator, app.kubernetes.io/part-of: huginn}
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9464"
    spec:
      containers:
        - name: coordinator
          image: huginn:latest
          command: ["huginn-coordinator"]
          env:
            - {name: HUGINN_LISTEN, value: "0.0.0.0:50051"}
            - {name: HUGINN_METRICS_LISTEN, value: "0.0.0.0:9464"}
          envFrom:
            - configMapRef: {name: huginn-config}
            - secretRef: {name: huginn-secrets}
          ports:
            - {name: grpc, containerPort: 50051}
            - {name: metrics, containerPort: 9464}
          readinessProbe:
            grpc: {port: 50051}
            periodSeconds: 5
          livenessProbe:
            grpc: {port: 50051}
            periodSeconds: 20
            failureThreshold: 6
          resources:
            requests: {cpu: 500m, memory: 128Mi}
            limits: {memory: 512Mi}
---
apiVersion: v1
kind: Service
metadata:
  name: huginn-coordinator
  labels: {app.kubernetes.io/name: huginn-coordinator, app.kubernetes.io/part-of: huginn}
spec:
  selector: {app.kubernetes.io/name: huginn-coordinator}
  ports:
    - {name: grpc, port: 50051, targetPort: grpc}
    - {name: metrics, port: 9464, targetPort: metrics}
