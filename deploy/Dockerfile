# One image for every gather3d process (router, world, robots, observer, orchestrator).
#   docker build -f deploy/Dockerfile -t gather3d .
FROM python:3.11-slim
WORKDIR /app
COPY pyproject.toml README.md ./
COPY gather3d ./gather3d
COPY transport ./transport
COPY world ./world
COPY robot_agent ./robot_agent
COPY observer ./observer
COPY orchestrator ./orchestrator
COPY sim ./sim
COPY deploy ./deploy
RUN pip install --no-cache-dir .
ENTRYPOINT ["gather3d"]
