# A local cluster: docker compose up --build --scale worker=3
# Videos to mine go in ./videos (mounted read-only in the workers as /videos):
#   huginn submit file:///videos/a.mp4 ...
services:
  postgres:
    image: postgres:15
    environment:
      POSTGRES_USER: huginn
      POSTGRES_PASSWORD: huginn
      POSTGRES_DB: huginn
    ports:
      - "127.0.0.1:5432:5432"
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "huginn"]
      interval: 2s
      retries: 30

  redis:
    image: redis:7
    command: ["redis-server", "--appendonly", "no", "--save", ""]

  coordinator:
    build:
      context: .
      dockerfile: deploy/Dockerfile
    image: huginn:latest
    command: ["huginn-coordinator"]
    environment:
      HUGINN_LISTEN: 0.0.0.0:50051
      HUGINN_METRICS_LISTEN: 0.0.0.0:9464
      # Inside the compose network only; set tokens before exposing the port elsewhere.
      HUGINN_ALLOW_INSECURE: "true"
      HUGINN_DATABASE_URL: postgres://huginn:huginn@postgres:5432/huginn
      HUGINN_REDIS_URL: redis://redis:6379
    ports:
      - "127.0.0.1:50051:50051"
      - "127.0.0.1:9464:9464"
    depends_on:
      postgres:
        condition: service_healthy
      redis:
        condition: service_started
    healthcheck:
      test: ["CMD", "huginn-worker", "--check", "--coordinator", "http://127.0.0.1:50051", "--connect-timeout", "2"]
      interval: 5s
      retries: 12

  worker:
    image: huginn:latest
    command: ["huginn-worker"]
    environment:
      HUGINN_COORDINATOR: http://coordinator:50051
      HUGINN_DATABASE_URL: postgres://huginn:huginn@postgres:5432/huginn
      HUGINN_ALLOW_ROOTS: /videos
      HUGINN_SCRATCH: /scratch
      HUGINN_HEALTH_LISTEN: 0.0.0.0:8081
      HUGINN_METRICS_LISTEN: 0.0.0.0:9465
      HUGINN_DRAIN_SECONDS: "50"
    volumes:
      - ./videos:/videos:ro
    depends_on:
      coordinator:
        condition: service_healthy
    stop_grace_period: 60s
