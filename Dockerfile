# br2lab in one CPU-only image, built from its wheel: the service (the default command) and,
# with another command, the simulated bridge (docker-compose.yml starts both).
#   docker build -t br2lab .
#   docker run -p 127.0.0.1:8000:8000 -v br2lab-data:/data br2lab    UI and API on :8000
# tests/deploy/test_image.py builds and starts what this file says, without a Docker engine:
# it knows each RUN line below, so a new one needs a word there too.

# -- build: the wheel, from the sources the COPY lines name (.dockerignore keeps out the rest) --
FROM python:3.11-slim AS build
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /src
COPY pyproject.toml README.md ./
COPY br2lab br2lab
COPY hardware/br2bridge hardware/br2bridge
COPY policies policies
COPY models models
COPY rigs rigs
COPY web web
COPY arms arms
RUN pip wheel --no-deps --wheel-dir /wheels .

# -- runtime: the wheel and CPU-only torch, run by a user of its own ---------------------------
FROM python:3.11-slim
ENV PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
# CPU-only torch first, pinned: an unpinned torch pulls a CUDA build of several GB.
RUN pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu
RUN --mount=type=bind,from=build,source=/wheels,target=/wheels pip install /wheels/*.whl
RUN useradd --create-home --uid 1000 br2lab && mkdir -p /data && chown br2lab /data
USER br2lab
WORKDIR /home/br2lab
# the run store, the token, fitted models and the tip-table cache: one volume
ENV BR2LAB_DATA_DIR=/data BR2LAB_CACHE_DIR=/data/cache
VOLUME /data
EXPOSE 8000 5555
HEALTHCHECK --interval=10s --timeout=3s --start-period=60s --retries=3 CMD ["python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/health', timeout=2)"]
CMD ["br2lab", "serve", "--host", "0.0.0.0", "--port", "8000"]
