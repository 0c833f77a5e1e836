# vlma-server with its archive on a named volume.
#   docker compose -f docker/compose.yaml up -d --build
#   docker compose -f docker/compose.yaml exec vlma-server \
#     vlma-server token create --data-dir /data --role admin --name ops   # prints the token once
#   VLMA_TOKEN=... vlma --server 127.0.0.1:50051 assets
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
    # Published on the host's loopback only. To serve other machines, give the server a
    # certificate (command: below) and a token to each client, then publish on the address
    # they reach, e.g. "10.0.0.5:50051:50051" -- see README "In a container".
    ports:
      - "127.0.0.1:50051:50051"  # gRPC (AlignmentService)
      - "127.0.0.1:8080:8080"    # REST gateway, /healthz, /metrics
    # With TLS (certificate files in ./certs, readable by uid 10001):
    # command: ["--tls-cert", "/certs/server.pem", "--tls-key", "/certs/server.key"]
    volumes:
      - vlma-data:/data
      # - ./certs:/certs:ro
volumes:
  vlma-data:
