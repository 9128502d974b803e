# One image for every VIPER-RL process (learner ranks, actors, captioning service, eval/explain).
# Build from the repository root:  docker build -f deploy/Dockerfile -t viper-rl .
# Debian 12 packages only (libtorch 1.13 is CPU-only there); a CUDA build would start from an
# image with a CUDA libtorch and set Torch_DIR, the sources are the same.
FROM debian:12 AS build
ENV DEBIAN_FRONTEND=noninteractive
WORKDIR /src
COPY scripts/install_deps.sh scripts/install_deps.sh
RUN bash scripts/install_deps.sh && rm -rf /var/lib/apt/lists/*
COPY . .
RUN rm -rf build && scripts/build.sh viper

FROM debian:12
ENV DEBIAN_FRONTEND=noninteractive
# The runtime libraries of the packages the build used (their -dev packages pull them in; the
# image stays simple at the cost of size).
COPY scripts/install_deps.sh /tmp/install_deps.sh
RUN bash /tmp/install_deps.sh && rm -rf /var/lib/apt/lists/* /tmp/install_deps.sh
COPY --from=build /src/build/cli/viper /usr/local/bin/viper
COPY configs /opt/viper/configs
WORKDIR /var/lib/viper
# Models (policy base, captioner) and runs are volumes: /models and /var/lib/viper/runs.
ENTRYPOINT ["/usr/local/bin/viper"]
CMD ["--help"]
