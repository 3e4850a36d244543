# streamprim: the live FASTRAK classifier as a container.
#
#   docker build -f docker/Dockerfile -t streamprim .          (from the repository root)
#   docker run --rm --device /dev/fastrak:/dev/fastrak --group-add dialout \
#       streamprim run --port /dev/fastrak --broker mqtt://broker:1883 --tracker arm1
#
# Build arguments: EXTRAS, the optional extras installed with the package (default "lsl";
# "demo,lsl" adds the embedded broker and video encoders for `streamprim demo`).
# See docker/README.md and docs/deployment.md.

# ---- build: a wheel from the source tree (nothing of the tree reaches the runtime image)
FROM python:3.11-slim AS build
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /src
COPY pyproject.toml README.md LICENSE ./
COPY streamprim ./streamprim
COPY drivers/fastrak ./drivers/fastrak
COPY models ./models
RUN pip wheel --no-deps --wheel-dir /wheels .

# ---- runtime
FROM python:3.11-slim
ARG EXTRAS=lsl

# MuJoCo renders headless through EGL; with no GPU in the container Mesa's software
# rasteriser (llvmpipe, in libgl1-mesa-dri) does the work. libopengl0/libegl1 are the
# GLVND front ends MuJoCo and PyOpenGL load, libegl-mesa0 the vendor library behind them.
RUN apt-get update \
 && apt-get install -y --no-install-recommends \
        libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1 libgles2 libopengl0 libglvnd0 \
 && rm -rf /var/lib/apt/lists/*

ENV MUJOCO_GL=egl \
    PYOPENGL_PLATFORM=egl \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

COPY --from=build /wheels /wheels
# the last line compiles every per-frame kernel (IK, filter, alignment, spline) into the
# image, into NUMBA_CACHE_DIR (handed to the unprivileged user below: numba only reads a
# cache folder it can write), so that a container starts without compiling
ENV NUMBA_CACHE_DIR=/var/cache/streamprim/numba
RUN set -eu; whl="$(ls /wheels/streamprim-*.whl)"; \
    pip install "${whl}[${EXTRAS}]"; \
    rm -rf /wheels; \
    streamprim --version; \
    python -c "from streamprim.service.pipeline import warm_up; warm_up()"

# A dedicated unprivileged user. Group dialout owns serial devices on Debian (GID 20);
# when the host's dialout has another GID, add it at run time (`--group-add <gid>`,
# compose: `group_add`), since device permissions are checked against the host's GID.
RUN groupadd --system streamprim \
 && useradd --system --gid streamprim --groups dialout \
        --home-dir /var/lib/streamprim --create-home --shell /usr/sbin/nologin streamprim \
 && mkdir -p /etc/streamprim \
 && chown streamprim:streamprim /var/lib/streamprim \
 && chown -R streamprim:streamprim /var/cache/streamprim
USER streamprim
WORKDIR /var/lib/streamprim

# Where the serial device is expected inside the container (pass it with --device).
ENV STREAMPRIM_PORT=/dev/fastrak

# Healthy while the daemon's retained status topic says "online" (the daemon publishes it
# after connecting and replaces it with "offline", also as its last will). The broker and
# tracker come from the same STREAMPRIM_BROKER / STREAMPRIM_TRACKER variables the daemon uses.
HEALTHCHECK --interval=30s --timeout=10s --start-period=30s --retries=3 \
    CMD ["streamprim", "-q", "health", "--timeout", "5"]

ENTRYPOINT ["streamprim"]
CMD ["run", "--port", "/dev/fastrak"]
