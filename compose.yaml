# The cell as separate containers on one Zenoh network: a router and every component as its client.
# Each component reads the mounted cell file (CELL_FILE, default default.yaml) and connects to the
# router; clouds and recordings go to volumes.
# A second cell: run the same stack with CELL_FILE pointing at a cell YAML whose cell_id differs
# (every key is scancell/{cell_id}/...), connected to the same router.
x-scancell: &scancell
  build: .
  image: scancell:0.1.0
  restart: unless-stopped
  volumes:
    - ./cell/cells:/cells:ro
  depends_on: [router]

services:
  router:
    image: eclipse/zenoh:1.10.2        # same release as the eclipse-zenoh Python binding in pyproject.toml
    command: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting"]
    ports: ["7447:7447"]

  planner:
    <<: *scancell
    command: ["serve", "--cell", "/cells/${CELL_FILE:-default.yaml}", "--connect", "tcp/router:7447",
              "--workers", "2", "--queue", "2", "--state", "/data/state/${CELL_FILE:-default.yaml}.sqlite3"]
    volumes:
      - ./cell/cells:/cells:ro
      - state:/data/state

  robot:
    <<: *scancell
    command: ["sim", "robot", "--cell", "/cells/${CELL_FILE:-default.yaml}", "--connect", "tcp/router:7447"]

  scanner:
    <<: *scancell
    command: ["sim", "scanner", "--cell", "/cells/${CELL_FILE:-default.yaml}", "--connect", "tcp/router:7447"]

  assembler:
    <<: *scancell
    command: ["sim", "assembler", "--cell", "/cells/${CELL_FILE:-default.yaml}", "--connect", "tcp/router:7447",
              "--out", "/data/clouds"]
    volumes:
      - ./cell/cells:/cells:ro
      - clouds:/data/clouds

  recorder:
    <<: *scancell
    command: ["record", "--cell", "/cells/${CELL_FILE:-default.yaml}", "--connect", "tcp/router:7447",
              "--out", "/data/recordings"]
    volumes:
      - ./cell/cells:/cells:ro
      - recordings:/data/recordings

volumes:
  clouds:
  recordings:
  state:
