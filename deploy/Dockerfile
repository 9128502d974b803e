# One image for every VIPER-RL process: learner ranks, actors, the captioning service, the env
# service, eval/explain, and the quickstart. Build from the repository root:
#   podman build -f deploy/Dockerfile -t viper-rl .          (or docker build ...)
# BASE is any Debian 12 image: debian:12 from a registry, or one made with debootstrap and
# imported (deploy/README.md, "The image"): --build-arg BASE=localhost/debian:12.
#
# The build links PyTorch's own libtorch from the `torch` wheel that scripts/install_deps.sh pins
# (requirements.txt: CUDA 13, cuDNN and NCCL inside), its CUDA libraries included, so this one
# image is the CUDA image: it runs on CPU anywhere and on a GPU where the node's driver is mounted
# in (the NVIDIA device plugin / container toolkit; set policy.device: cuda and learner.backend:
# nccl in the run config).
ARG BASE=debian:12

FROM ${BASE} AS build
ENV DEBIAN_FRONTEND=noninteractive
WORKDIR /src
# pip's index and CA bundle, for a mirror or a TLS-intercepting proxy (build stage only), e.g.
#   -v /etc/ssl/certs/ca-certificates.crt:/run/host-ca.crt:ro --build-arg PIP_CERT=/run/host-ca.crt
ARG PIP_INDEX_URL
ARG PIP_CERT
# The packages and the venvs first (their own layer: it changes only with the pins).
COPY scripts/install_deps.sh scripts/install_deps.sh
COPY requirements.txt requirements.txt
COPY env/alfworld/requirements.txt env/alfworld/requirements.txt
COPY tests/deploy/requirements.txt tests/deploy/requirements.txt
RUN bash scripts/install_deps.sh && rm -rf /var/lib/apt/lists/*
# A CUDA 13.0 toolkit at /usr/local/cuda for CMake, so that the build links libtorch_cuda and
# c10d's NCCL backend (cmake/torch.cmake builds the CPU libraries only when it finds no toolkit):
# the headers and libraries of the venv's own CUDA wheels, plus what they lack from PyPI at the
# release of the wheel's nvrtc: nvcc with its crt headers and NVVM (torch's CMake config runs
# nvcc; nothing here compiles device code), CCCL's headers (cuda_fp16.h includes <nv/target>),
# the profiler API's header and culibos. Build stage only.
RUN set -eu; \
    site=$(echo "$(readlink -f .venv)"/lib/python3*/site-packages); root=/usr/local/cuda-13.0; \
    .venv/bin/python -m pip install -q --no-deps --target /tmp/cuda-wheels \
      nvidia-cuda-nvcc==13.0.88 nvidia-cuda-crt==13.0.88 nvidia-nvvm==13.0.88 \
      nvidia-cuda-cccl==13.0.85 nvidia-cuda-profiler-api==13.0.85 nvidia-cuda-culibos==13.0.85; \
    mkdir -p $root/include $root/lib; \
    mv /tmp/cuda-wheels/nvidia/cu13/bin /tmp/cuda-wheels/nvidia/cu13/nvvm $root/; \
    for d in "$site/nvidia/cu13/include" /tmp/cuda-wheels/nvidia/cu13/include; do \
      for e in "$d"/*; do [ -e "$root/include/${e##*/}" ] || cp -as "$e" "$root/include/"; done; \
    done; \
    for f in "$site"/nvidia/*/lib/lib*.so* "$site"/nvidia/cu13/lib/*.a /tmp/cuda-wheels/nvidia/cu13/lib/*; do \
      b=${f##*/}; ln -sfn "$f" "$root/lib/$b"; \
      case "$b" in *.so.*) ln -sfn "$f" "$root/lib/${b%%.so.*}.so" ;; esac; \
    done; \
    ln -s lib $root/lib64; ln -s cuda-13.0 /usr/local/cuda; \
    /usr/local/cuda/bin/nvcc --version | tail -1
ENV PATH=/usr/local/cuda/bin:$PATH CUDACXX=/usr/local/cuda/bin/nvcc
COPY . .
RUN rm -rf build && scripts/build.sh viper
# What the runtime stage takes, staged under /stage:
#  - the torch wheel's shared libraries, laid out as in site-packages (libtorch_cuda finds cuDNN,
#    cuBLAS, NCCL, ... through $ORIGIN/../../nvidia/*/lib), without headers or Python;
#  - the ALFWorld engine's venv (the env service's `alfworld` backend), its script and proto;
#  - the Debian packages that own the libraries `viper` loads (runtime-packages.txt).
RUN set -eu; \
    site=$(echo "$(readlink -f .venv)"/lib/python3*/site-packages); \
    mkdir -p /stage/opt/viper/site/torch /stage/opt/viper/site/nvidia /stage/opt/viper/env /stage/opt/viper/proto; \
    cp -a "$site/torch/lib" /stage/opt/viper/site/torch/lib; \
    rm -f /stage/opt/viper/site/torch/lib/libtorch_python.so; \
    for d in "$site"/nvidia/*/lib; do \
      n=$(basename "$(dirname "$d")"); mkdir -p "/stage/opt/viper/site/nvidia/$n"; cp -a "$d" "/stage/opt/viper/site/nvidia/$n/lib"; \
    done; \
    cp -a "$(readlink -f .venv-alfworld)" /stage/opt/viper/venv-alfworld; \
    cp -a env/alfworld /stage/opt/viper/env/alfworld; rm -f /stage/opt/viper/env/alfworld/requirements.txt; \
    cp proto/env.proto /stage/opt/viper/proto/; \
    ldd build/cli/viper | grep -q libtorch_cuda || { echo "viper was built without CUDA" >&2; exit 1; }; \
    install -D -m 755 build/cli/viper /stage/usr/local/bin/viper; \
    ldd build/cli/viper | awk '$3 ~ "^/" {print $3}' | grep -v /site-packages/ | sort -u > /tmp/libs; \
    for lib in $(cat /tmp/libs); do \
      real=$(readlink -f "$lib"); owner=""; \
      for path in "$lib" "/usr$lib" "$real" "${real#/usr}"; do \
        owner=$(dpkg -S "$path" 2>/dev/null | grep -v '^diversion' | head -1 | cut -d: -f1) && [ -n "$owner" ] && break; \
      done; \
      [ -n "$owner" ] || { echo "no Debian package owns $lib ($real)" >&2; exit 1; }; \
      echo "$owner"; \
    done > /tmp/owners; \
    sort -u /tmp/owners > /stage/runtime-packages.txt; \
    echo "runtime packages ($(wc -l < /stage/runtime-packages.txt)): $(tr '\n' ' ' < /stage/runtime-packages.txt)"

FROM ${BASE}
ENV DEBIAN_FRONTEND=noninteractive
COPY --from=build /stage/runtime-packages.txt /tmp/runtime-packages.txt
# The runtime libraries `viper` links (from its ldd) and python3 (the ALFWorld engine's venv, the
# quickstart's table). The learner ranks' exec probe needs only sh and awk (mawk, in the base).
RUN apt-get update -qq \
    && xargs -a /tmp/runtime-packages.txt apt-get install -y -qq --no-install-recommends python3 \
    && rm -rf /var/lib/apt/lists/* /tmp/runtime-packages.txt
COPY --from=build /stage/opt/viper /opt/viper
COPY --from=build /stage/usr/local/bin/viper /usr/local/bin/viper
# The binary's RUNPATH names the build tree's venv; the loader finds the copied libraries here.
RUN echo /opt/viper/site/torch/lib > /etc/ld.so.conf.d/viper-torch.conf && ldconfig \
    && if ldd /usr/local/bin/viper | grep -F 'not found'; then exit 1; fi
# VIPER: the binary scripts/quickstart.sh runs instead of installing and building one.
ENV VIPER_ALFWORLD_PYTHON=/opt/viper/venv-alfworld/bin/python \
    VIPER_ALFWORLD_SERVICE=/opt/viper/env/alfworld/alfworld_service.py \
    VIPER=/usr/local/bin/viper
# /opt/viper is laid out like the source tree for what runs need: configs/, the quickstart
# (`podman run --entrypoint /opt/viper/scripts/quickstart.sh IMAGE --smoke`), and
# runs/ -> /var/lib/viper/runs (the volume for WALs, checkpoints and metrics).
COPY configs /opt/viper/configs
COPY scripts/quickstart.sh /opt/viper/scripts/quickstart.sh
RUN mkdir -p /var/lib/viper/runs && ln -s /var/lib/viper/runs /opt/viper/runs
WORKDIR /var/lib/viper
# Models (policy base, captioner) are mounted at /models; runs live in /var/lib/viper/runs.
ENTRYPOINT ["/usr/local/bin/viper"]
CMD ["--help"]
