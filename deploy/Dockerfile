# One image for every gather3d process: the `gather3d` console script, one subcommand per role
# (router, world, robots, observer, drive; see deploy/compose.yaml).
#   docker build -f deploy/Dockerfile -t gather3d .
# Two stages: the build stage installs gather3d into a venv (all dependencies come as wheels: no
# compiler anywhere); the final stage is the same base with only that venv and a non-root user.
FROM python:3.11-slim AS build
COPY deploy/build-ca/ /build/ca/
COPY pyproject.toml README.md /src/
COPY gather3d /src/gather3d
COPY transport /src/transport
COPY world /src/world
COPY robot_agent /src/robot_agent
COPY observer /src/observer
COPY orchestrator /src/orchestrator
COPY sim /src/sim
RUN set -eu; \
    for ca in /build/ca/*.crt; do if [ -f "$ca" ]; then export PIP_CERT="$ca"; fi; done; \
    python3 -m venv /opt/gather3d; \
    /opt/gather3d/bin/pip install --no-cache-dir --disable-pip-version-check /src

FROM python:3.11-slim
RUN useradd --create-home --uid 10001 --user-group gather3d
COPY --from=build /opt/gather3d /opt/gather3d
ENV PATH=/opt/gather3d/bin:$PATH
USER gather3d
WORKDIR /home/gather3d
ENTRYPOINT ["gather3d"]
CMD ["--help"]
