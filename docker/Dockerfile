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
COPY . .
# As root setup.sh runs apt-get itself (no sudo); it builds every target into build/.
RUN VLMA_BUILD_DIR=build VLMA_JOBS="${VLMA_JOBS:-$(nproc)}" scripts/setup.sh \
 && strip build/bin/vlma-server build/bin/vlma build/bin/vlma-sim

# ---- runtime: the binaries and the shared libraries they load ----------------------------
FROM debian:12-slim
ARG DEBIAN_FRONTEND=noninteractive
# Runtime libraries. Derived from the built binaries with
#   docker/runtime-packages.sh build/bin/vlma-server build/bin/vlma build/bin/vlma-sim
# which maps each ELF NEEDED entry (readelf -d) through ldd to its file and then with
# dpkg -S to the Debian package that owns it; apt adds their dependencies. libc6,
# libgcc-s1 and libstdc++6 are in the base image. libatlas3-base provides liblapack.so.3
# and libf77blas.so.3 (Ceres links them). Re-run the script after changing what the
# binaries link; the ldd check below fails the build when a library is missing.
# curl: the HEALTHCHECK.
RUN apt-get update \
 && apt-get install -y --no-install-recommends \
      libabsl20220623 \
      libatlas3-base \
      libcholmod3 \
      libcpp-httplib0.11 \
      libcxsparse3 \
      libgomp1 \
      libgoogle-glog0v6 \
      libgrpc++1.51 \
      libgrpc29 \
      libopencv-calib3d406 \
      libopencv-core406 \
      libopencv-features2d406 \
      libopencv-imgcodecs406 \
      libopencv-imgproc406 \
      libprotobuf32 \
      libsqlite3-0 \
      libssl3 \
      zlib1g \
      curl ca-certificates \
 && rm -rf /var/lib/apt/lists/*

COPY --from=build /src/build/bin/vlma-server /src/build/bin/vlma /src/build/bin/vlma-sim /usr/local/bin/
RUN if ldd /usr/local/bin/vlma-server /usr/local/bin/vlma /usr/local/bin/vlma-sim | grep 'not found'; then \
      echo 'missing runtime libraries: update the package list (docker/runtime-packages.sh)' >&2; exit 1; \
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
HEALTHCHECK --interval=30s --timeout=5s --start-period=60s --retries=3 \
  CMD curl -fsS http://127.0.0.1:8080/healthz || exit 1
ENTRYPOINT ["vlma-server", "--data-dir", "/data", "--grpc", "0.0.0.0:50051", "--http", "0.0.0.0:8080"]
