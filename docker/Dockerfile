# One image for every role of a fluidswarm deployment: the entrypoint is `fluidswarm`,
# the compose service chooses the subcommand (router, fieldsvc, run, agent).
#
# The project and its dependencies are installed from the wheels in the build context's
# wheels/ folder, never from the network, so the same file builds on a host without a
# registry or package index. `fluidswarm deploy` makes that context in its cache folder
# (~/.cache/fluidswarm/docker/build-*/context: this file, .dockerignore, wheels/ with a
# wheel of the installed fluidswarm and of each dependency at the host's versions) and
# builds it (docs/deploy.md, "The image"):
#   offline (this machine): docker/build-base.sh, then
#     docker build --pull=false --build-arg BASE_IMAGE=fluidswarm-base:bookworm-v2 ...
#   with a registry: the default base, an official slim Python 3.11 image.
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE}

COPY wheels/ /tmp/wheels/
RUN python3 -m venv /opt/fluidswarm \
    && /opt/fluidswarm/bin/pip install --no-cache-dir --no-index --find-links /tmp/wheels \
        --disable-pip-version-check fluidswarm \
    && rm -rf /tmp/wheels

ENV PATH=/opt/fluidswarm/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    MPLBACKEND=Agg \
    LANG=C.UTF-8
WORKDIR /work
ENTRYPOINT ["fluidswarm"]
CMD ["--help"]
