# One image for every process of the swarm; docker-compose.yml picks the command.
FROM python:3.11-slim
WORKDIR /opt/cgvf-swarm
COPY pyproject.toml README.md ./
COPY cgvf ./cgvf
COPY swarm ./swarm
COPY agent ./agent
COPY target ./target
COPY bridge ./bridge
COPY simhost ./simhost
COPY scenarios ./scenarios
RUN pip install --no-cache-dir .
ENTRYPOINT []
