# gpubake bake service for headless servers: Debian 12 + Mesa (EGL + llvmpipe, OSMesa fallback).
#
# Build from the repository root:
#     docker build -f docker/Dockerfile -t gpubake .
# Run the service (the token is required; publish on loopback unless a proxy fronts it):
#     docker run -d -e GPUBAKE_TOKEN="$(openssl rand -hex 32)" -p 127.0.0.1:8000:8000 \
#         -v gpubake-data:/data gpubake --workers 2
# One-off bakes use the same image:
#     docker run --rm -v "$PWD:/work" --entrypoint gpubake gpubake bake /work/scene.glb -o /work/out
#
# llvmpipe renders with one thread per core; `-e LP_NUM_THREADS=N` is honoured as given
# (the image sets no value; with N workers and no LP_NUM_THREADS each worker gets cores/N).
FROM python:3.11-slim-bookworm

# The same system packages as the README's apt line.
RUN apt-get update \
 && apt-get install -y --no-install-recommends \
        libegl1 libegl-mesa0 libgl1-mesa-dri libgles2 libosmesa6 \
 && rm -rf /var/lib/apt/lists/*

COPY . /src
RUN pip install --no-cache-dir "/src[service]" && rm -rf /src

RUN useradd --create-home --uid 10001 gpubake \
 && mkdir -p /data \
 && chown gpubake:gpubake /data
USER gpubake
WORKDIR /home/gpubake
VOLUME ["/data"]

# Inside the container the service listens on all interfaces, to be reachable through the
# published port; it still refuses to start without GPUBAKE_TOKEN (or --token-file).
ENV PYTHONUNBUFFERED=1 \
    GPUBAKE_DATA_DIR=/data \
    GPUBAKE_HOST=0.0.0.0 \
    GPUBAKE_PORT=8000
EXPOSE 8000

HEALTHCHECK --interval=30s --timeout=5s --start-period=20s \
    CMD ["python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/health', timeout=4)"]

# `docker run ... gpubake --workers 4 --max-pages 32` appends serve options.
ENTRYPOINT ["gpubake", "serve"]
