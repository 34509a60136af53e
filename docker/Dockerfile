# gpubake for headless servers: Debian 12 + Mesa (EGL + llvmpipe, OSMesa fallback).
# Build from the repository root:  docker build -f docker/Dockerfile -t gpubake .
FROM python:3.11-slim-bookworm

# The same system packages as the README's apt line.
RUN apt-get update \
 && apt-get install -y --no-install-recommends \
        libegl1 libegl-mesa0 libgl1-mesa-dri libgles2 libosmesa6 \
 && rm -rf /var/lib/apt/lists/*

COPY . /src
RUN pip install --no-cache-dir /src && rm -rf /src

RUN useradd --create-home --uid 10001 gpubake
USER gpubake
WORKDIR /home/gpubake

# llvmpipe uses one thread per core; `docker run -e LP_NUM_THREADS=N` overrides it.
ENV PYTHONUNBUFFERED=1

ENTRYPOINT ["gpubake"]
CMD ["--help"]
