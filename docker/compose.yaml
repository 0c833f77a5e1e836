# vlma-server with its archive on a named volume.
#   docker compose -f docker/compose.yaml up -d --build
#   vlma --server 127.0.0.1:50051 assets
#   curl http://127.0.0.1:8080/healthz
# The healthcheck comes from the image (docker/Dockerfile HEALTHCHECK).
name: vlma
services:
  vlma-server:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: vlma:latest
    restart: unless-stopped
    ports:
      - "50051:50051"  # gRPC (AlignmentService)
      - "8080:8080"    # REST gateway, /healthz, /metrics
    volumes:
      - vlma-data:/data
volumes:
  vlma-data:
