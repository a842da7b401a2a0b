# asv-autopilot as a BlueOS extension (BlueBoat): the onboard service of docs/operator.md in a container.
# Build from the repository's top: docker build -f mission/service/Dockerfile -t asv-autopilot .
# BlueOS reads the LABELs below in its extension manager. Not built or run here (no Docker engine on the
# project's machine); tests/test_service_files.py checks its contents. Point readme and links at where your
# copy is published.
FROM python:3.11-slim-bookworm

WORKDIR /app
COPY pyproject.toml README.md ./
COPY autopilot ./autopilot
COPY sitl ./sitl
COPY mission ./mission
COPY tools ./tools
RUN pip install --no-cache-dir . && mkdir -p /data/runs

# the mission file (hull, gains, [safety], the default path) in the bound folder, the blueboat's if none yet;
# BlueOS's MAVLink router sends the flight controller's traffic to udp 14540 (add a UDP client endpoint there)
CMD ["sh", "-c", "[ -f /data/mission.toml ] || cp /app/mission/examples/blueboat.toml /data/mission.toml; \
exec asv-autopilot /data/mission.toml --standby --vehicle ardupilot-rover --origin ekf \
--link udpin:0.0.0.0:14540 --runs /data/runs --rerun off"]

LABEL version="0.1.0"
LABEL type="device-integration"
LABEL tags='["navigation", "autopilot", "path-following", "boat", "mavlink"]'
LABEL readme="https://raw.githubusercontent.com/asv-autopilot/asv-autopilot/main/docs/operator.md"
LABEL authors='[{"name": "asv-autopilot developers", "email": "asv-autopilot@example.org"}]'
LABEL company='{"about": "An open-source path-following autopilot for small surface vessels", "name": "asv-autopilot", "email": "asv-autopilot@example.org"}'
LABEL links='{"website": "https://github.com/asv-autopilot/asv-autopilot", "support": "https://github.com/asv-autopilot/asv-autopilot/issues"}'
LABEL requirements="core >= 1.1"
LABEL permissions='{\
  "NetworkMode": "host",\
  "HostConfig": {\
    "NetworkMode": "host",\
    "Binds": ["/usr/blueos/extensions/asv-autopilot:/data"],\
    "RestartPolicy": {"Name": "unless-stopped"}\
  }\
}'
