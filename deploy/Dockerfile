# One image with all three binaries: huginn, huginn-coordinator, huginn-worker.
# Build from the repository root: docker build -f deploy/Dockerfile -t huginn .
FROM rust:1.94-bookworm AS build
RUN apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
      pkg-config clang libclang-dev \
      libavcodec-dev libavformat-dev libavutil-dev libswscale-dev libavfilter-dev libavdevice-dev \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY . .
RUN cargo build --release --workspace --bins

FROM debian:bookworm-slim
RUN apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
      ca-certificates libavcodec59 libavformat59 libavutil57 libswscale6 libavfilter8 libavdevice59 \
    && rm -rf /var/lib/apt/lists/*
COPY --from=build /src/target/release/huginn /src/target/release/huginn-coordinator \
     /src/target/release/huginn-worker /usr/local/bin/
RUN useradd --system --uid 10001 huginn
USER huginn
ENTRYPOINT []
