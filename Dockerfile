# br2lab: the service (and, with another command, the sim bridge) in one CPU-only image.
#   docker compose up            the service on http://127.0.0.1:8000 and a sim bridge over ZeroMQ
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /app

# CPU-only torch first, pinned: an unpinned torch pulls a CUDA build of several GB.
RUN pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu

COPY pyproject.toml README.md ./
COPY br2lab br2lab
COPY hardware hardware
COPY policies policies
COPY rigs rigs
COPY web web
# Editable, so the service finds policies/, rigs/ and web/ beside the package, as in a checkout.
RUN pip install -e .

RUN useradd --create-home br2lab && mkdir -p /data && chown br2lab /data
USER br2lab
ENV BR2LAB_DATA_DIR=/data BR2LAB_CACHE_DIR=/data/cache
EXPOSE 8000 5555
CMD ["br2lab", "serve", "--host", "0.0.0.0", "--port", "8000"]
