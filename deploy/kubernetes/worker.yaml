# Workers: scale freely (KEDA does it on queue depth, keda-scaledobject.yaml). On SIGTERM a
# worker stops leasing and finishes its videos within HUGINN_DRAIN_SECONDS, then hands back
# what is left (not counted as an attempt); the grace period leaves room for that.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: huginn-worker
  labels: {app.kubernetes.io/name: huginn-worker, app.kubernetes.io/part-of: huginn}
spec:
  replicas: 3
  selector:
    matchLabels: {app.kubernetes.io/name: huginn-worker}
  template:
    metadata:
      labels: {app.kubernetes.io/name: huginn-worker, app.kubernetes.io/part-of: huginn}
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9465"
    spec:
      terminationGracePeriodSeconds: 660
      containers:
        - name: worker
          image: huginn:latest
          command: ["huginn-worker"]
          args: ["--concurrency", "1"]
          env:
            - {name: HUGINN_DRAIN_SECONDS, value: "600"}
            - {name: HUGINN_HEALTH_LISTEN, value: "0.0.0.0:8081"}
            - {name: HUGINN_METRICS_LISTEN, value: "0.0.0.0:9465"}
            - {name: HUGINN_SCRATCH, value: /scratch}
            - {name: HUGINN_ALLOW_ROOTS, value: /videos}
            - name: HUGINN_WORKER_ID
              valueFrom: {fieldRef: {fieldPath: metadata.name}}
          envFrom:
            - configMapRef: {name: huginn-config}
            - secretRef: {name: huginn-secrets}
          ports:
            - {name: health, containerPort: 8081}
            - {name: metrics, containerPort: 9465}
          readinessProbe:
            grpc: {port: 8081}
            periodSeconds: 10
          lifecycle:
            # The drain hook: ask the worker to drain (SIGTERM to PID 1) and wait until it
            # has, so Kubernetes' own SIGTERM finds it done.
            preStop:
              exec:
                command: ["/bin/sh", "-c", "kill -TERM 1; while kill -0 1 2>/dev/null; do sleep 1; done"]
          volumeMounts:
            - {name: scratch, mountPath: /scratch}
            - {name: videos, mountPath: /videos, readOnly: true}
          resources:
            requests: {cpu: "2", memory: 4Gi}
            limits: {memory: 8Gi}
      volumes:
        - name: scratch
          emptyDir: {sizeLimit: 50Gi}
        - name: videos
          emptyDir: {}
