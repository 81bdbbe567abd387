# The brnes image: one image for the router, the environment, agents, rogues and spies.
# Build from the repository root:  docker build -f docker/Dockerfile -t brnes .
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    NUMBA_CACHE_DIR=/var/cache/brnes-numba

WORKDIR /opt/brnes
COPY pyproject.toml README.md ./
COPY brnes ./brnes
COPY cli ./cli
COPY daemons ./daemons
COPY records ./records
COPY experiments ./experiments
RUN pip install . \
    # compile the kernels once at build time, so containers start learning at once
    && brnes sim --episodes 2 --seed 0 --out /tmp/warm-up >/dev/null \
    && rm -rf /tmp/warm-up

WORKDIR /runs
ENTRYPOINT ["brnes"]
CMD ["--help"]
