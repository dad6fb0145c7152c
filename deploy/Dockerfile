# One image with all three binaries: huginn, huginn-coordinator, huginn-worker.
# Build from the repository root: docker build -f deploy/Dockerfile -t huginn:latest .
FROM rust:1.94-bookworm AS build
RUN apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
      pkg-config clang libclang-dev libopencv-dev \
      libavcodec-dev libavformat-dev libavutil-dev libswscale-dev libavfilter-dev libavdevice-dev \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY . .
RUN cargo build --release --workspace --bins

FROM debian:bookworm-slim
# FFmpeg and OpenCV at run time; yt-dlp for youtube: sources; libclang because the OpenCV
# and FFmpeg bindings load it at run time.
RUN apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
      ca-certificates libavcodec59 libavformat59 libavutil57 libswscale6 libavfilter8 libavdevice59 \
      libopencv-core406 libopencv-imgproc406 libopencv-features2d406 libopencv-calib3d406 libopencv-flann406 \
      libclang1-14 yt-dlp \
    && rm -rf /var/lib/apt/lists/*
COPY --from=build /src/target/release/huginn /src/target/release/huginn-coordinator \
     /src/target/release/huginn-worker /usr/local/bin/
RUN useradd --system --uid 10001 huginn && mkdir -p /scratch /videos && chown huginn /scratch
USER huginn
ENTRYPOINT []
