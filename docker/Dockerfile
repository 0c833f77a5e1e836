# vlma-server image. Build from the repository root:
#   docker build -f docker/Dockerfile -t vlma .
#   docker run -d --name vlma -p 50051:50051 -p 8080:8080 -v vlma-data:/data vlma
#   docker exec vlma vlma assets          # the client is in the image too
# or use docker/compose.yaml.

# ---- build: the Debian packages and the build itself come from scripts/setup.sh --------
FROM debian:12 AS build
ARG DEBIAN_FRONTEND=noninteractive
# Parallel compile jobs (setup.sh's VLMA_JOBS; default: all cores of the builder).
ARG VLMA_JOBS=
WORKDIR /src
# The packages first, in a layer of their own: it stays cached while the sources change.
# As root setup.sh runs apt-get itself (no sudo); only the build packages (no chromium,
# gtest or python test tools).
COPY scripts/setup.sh scripts/setup.sh
RUN VLMA_SETUP_PACKAGES=build VLMA_SETUP_ONLY=packages scripts/setup.sh \
 && rm -rf /var/lib/apt/lists/* /var/cache/apt/archives/*.deb
COPY . .
# Only the three shipped programs are built (no tests, benchmarks or fuzz targets),
# stripped, and the Debian packages owning the shared libraries they load are listed for
# the runtime stage (docker/runtime-packages.sh: ELF NEEDED -> ldd -> dpkg -S).
RUN VLMA_SETUP_PACKAGES=build VLMA_BUILD_DIR=build VLMA_JOBS="${VLMA_JOBS:-$(nproc)}" VLMA_CMAKE_ARGS=-DVLMA_BUILD_TESTS=OFF \
      VLMA_TARGETS="vlma-server vlma vlma-sim" scripts/setup.sh \
 && mkdir -p /out \
 && strip --strip-all -o /out/vlma-server build/bin/vlma-server \
 && strip --strip-all -o /out/vlma build/bin/vlma \
 && strip --strip-all -o /out/vlma-sim build/bin/vlma-sim \
 && docker/runtime-packages.sh /out/vlma-server /out/vlma /out/vlma-sim > /out/runtime-packages.txt \
 && cat /out/runtime-packages.txt

# ---- runtime: the binaries and the shared libraries they load ----------------------------
FROM debian:12-slim
ARG DEBIAN_FRONTEND=noninteractive
# Runtime libraries only (no -dev packages, no compiler): the list derived in the build
# stage, so it follows what the binaries link. libc6, libgcc-s1 and libstdc++6 are in the
# base image; apt adds the rest as dependencies, without recommends. The ldd check below
# fails the build when a library is still missing. curl: the HEALTHCHECK.
COPY --from=build /out/runtime-packages.txt /tmp/runtime-packages.txt
RUN apt-get update \
 && xargs -a /tmp/runtime-packages.txt apt-get install -y --no-install-recommends curl ca-certificates \
 && rm -rf /var/lib/apt/lists/* /var/cache/apt/archives/*.deb /tmp/runtime-packages.txt

COPY --from=build /out/vlma-server /out/vlma /out/vlma-sim /usr/local/bin/
RUN if ldd /usr/local/bin/vlma-server /usr/local/bin/vlma /usr/local/bin/vlma-sim | grep 'not found'; then \
      echo 'missing runtime libraries (docker/runtime-packages.sh)' >&2; exit 1; \
    fi

# Non-root user owning the archive. A new named volume takes /data's owner from the image.
RUN useradd --system --uid 10001 --user-group --home-dir /data --no-create-home --shell /usr/sbin/nologin vlma \
 && mkdir -p /data && chown vlma:vlma /data
USER vlma
WORKDIR /data
VOLUME /data

# 50051: gRPC (vlma.v1.AlignmentService); 8080: REST gateway, /healthz, /metrics.
EXPOSE 50051 8080
ENV VLMA_SERVER=127.0.0.1:50051
# The health check's port: set it (-e VLMA_HTTP_PORT=...) when --http names another one.
ENV VLMA_HTTP_PORT=8080
# HEALTHCHECK is a Docker image-format field: the OCI image format has no health check, so
# build with `podman build --format docker` (buildah warns and drops it otherwise). With
# --tls-cert the listener speaks HTTPS: the check tries both (-k: loopback, the server's own
# certificate). Podman runs it on `podman healthcheck run` (or its systemd timer).
HEALTHCHECK --interval=30s --timeout=5s --start-period=60s --retries=3 \
  CMD curl -fsS --max-time 4 "http://127.0.0.1:${VLMA_HTTP_PORT}/healthz" || curl -fsSk --max-time 4 "https://127.0.0.1:${VLMA_HTTP_PORT}/healthz" || exit 1
ENTRYPOINT ["vlma-server", "--data-dir", "/data", "--grpc", "0.0.0.0:50051", "--http", "0.0.0.0:8080"]
