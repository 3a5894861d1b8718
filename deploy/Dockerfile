# The teleoperation server. Build from the repository root:
#   docker build -f deploy/Dockerfile -t momart-server .
# or run it with the TURN server: docker compose -f deploy/compose.yaml up (see compose.yaml).

FROM rust:1-bookworm AS build
# nasm: openh264's assembly, about 2.5x faster H264 encoding.
RUN apt-get update \
 && apt-get install -y --no-install-recommends nasm \
 && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY . .
RUN cargo build --release --locked -p momart-server \
 && install -D target/release/momart-server /out/momart-server

FROM debian:bookworm-slim
# curl for the health check, ca-certificates for nothing but good manners.
RUN apt-get update \
 && apt-get install -y --no-install-recommends curl ca-certificates \
 && rm -rf /var/lib/apt/lists/* \
 && useradd --system --uid 10001 --home-dir /data --shell /usr/sbin/nologin momart \
 && mkdir -p /data/episodes /data/tls \
 && chown -R momart /data
COPY --from=build /out/momart-server /usr/local/bin/momart-server
# The robot's URDF and meshes, read at run time.
COPY assets /opt/momart/assets
ENV MOMART_ASSETS=/opt/momart/assets \
    MOMART_DATA_DIR=/data \
    MOMART_BIND=0.0.0.0:8443
USER momart
WORKDIR /data
# Episodes, and the self-signed certificate kept across restarts.
VOLUME ["/data/episodes", "/data/tls"]
EXPOSE 8443/tcp
HEALTHCHECK --interval=10s --timeout=3s --start-period=5s \
  CMD curl -fsk https://127.0.0.1:8443/healthz || curl -fs http://127.0.0.1:8443/healthz || exit 1
# `docker stop` (SIGTERM), like Ctrl-C, finishes the open episodes before the server exits.
ENTRYPOINT ["/usr/local/bin/momart-server"]
