# Scales the workers on the coordinator's queue depth (ready videos), read from Prometheus:
# one worker per 4 ready videos, up to 200; none when the queue is empty.
apiVersion: keda.sh/v1alpha1
kind: ScaledObject
metadata:
  name: huginn-worker
  labels: {app.kubernetes.io/part-of: huginn}
spec:
  scaleTargetRef:
    name: huginn-worker
  minReplicaCount: 0
  maxReplicaCount: 200
  cooldownPeriod: 300
  triggers:
    - type: prometheus
      metadata:
        serverAddress: http://prometheus-server.monitoring.svc:80
        query: max(huginn_queue_videos{state="ready"}) + max(huginn_queue_videos{state="leased"})
        threshold: "4"
