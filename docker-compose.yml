# A local cluster: docker compose up --build --scale worker=3
services:
  postgres:
    image: postgres:15
    environment:
      POSTGRES_USER: huginn
      POSTGRES_PASSWORD: huginn
      POSTGRES_DB: huginn
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "huginn"]
      interval: 2s
      retries: 30

  redis:
    image: redis:7
    command: ["redis-server", "--appendonly", "yes"]

  coordinator:
    build:
      context: .
      dockerfile: deploy/Dockerfile
    image: huginn:latest
    command: ["huginn-coordinator"]
    environment:
      HUGINN_LISTEN: 0.0.0.0:50051
      # Inside the compose network only; set tokens before exposing the port elsewhere.
      HUGINN_ALLOW_INSECURE: "true"
      HUGINN_DATABASE_URL: postgres://huginn:huginn@postgres:5432/huginn
      HUGINN_REDIS_URL: redis://redis:6379
    ports:
      - "127.0.0.1:50051:50051"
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
    depends_on:
      coordinator:
        condition: service_healthy
    stop_grace_period: 60s
