# The cell as separate containers on one Zenoh network: a router and every component as its client.
# Secure by default: the `secure` step generates (once, into the private `secure` volume) an account
# per role, the router's default-deny allow-list, TLS certificates for every link and the Ed25519
# signing keys; nothing secret is in the repository. Each component connects with its own role's
# configuration and the cell file that lists the public keys (/secure/<cell_id>/cell.yaml).
# A second cell: run `scancell secure init` with both cell files (--cell a.yaml --cell b.yaml) so the
# router's allow-list holds both, and start the second stack with CELL_ID set to its cell_id.
x-scancell: &scancell
  build: .
  image: scancell:0.1.0
  restart: unless-stopped
  volumes:
    - ./cell/cells:/cells:ro
    - secure:/secure:ro
  depends_on:
    router:
      condition: service_started

services:
  secure:
    build: .
    image: scancell:0.1.0
    command: ["secure", "init", "--out", "/secure", "--cell", "/cells/${CELL_FILE:-default.yaml}", "--listen",
              "tcp/0.0.0.0:7447", "--connect", "tcp/router:7447", "--tls", "--operator", "operator", "--if-missing"]
    volumes:
      - ./cell/cells:/cells:ro
      - secure:/secure

  router:
    image: eclipse/zenoh:1.10.2        # same release as the eclipse-zenoh Python binding in pyproject.toml
    command: ["-c", "/secure/router.json5"]
    ports: ["127.0.0.1:7447:7447"]     # TLS, client certificates and passwords; publish wider only on purpose
    volumes:
      - secure:/secure:ro
    depends_on:
      secure:
        condition: service_completed_successfully

  planner:
    <<: *scancell
    command: ["serve", "--cell", "/secure/${CELL_ID:-cell1}/cell.yaml", "--zenoh", "/secure/${CELL_ID:-cell1}/planner.json5",
              "--signing-key", "/secure/${CELL_ID:-cell1}/planner.key", "--workers", "2", "--queue", "2",
              "--state", "/data/state/${CELL_ID:-cell1}.sqlite3"]
    volumes:
      - secure:/secure:ro
      - state:/data/state

  robot:
    <<: *scancell
    command: ["sim", "robot", "--cell", "/secure/${CELL_ID:-cell1}/cell.yaml", "--zenoh", "/secure/${CELL_ID:-cell1}/robot.json5",
              "--replay-db", "/data/state/robot-${CELL_ID:-cell1}.sqlite3"]   # what ran, kept across restarts
    volumes:
      - secure:/secure:ro
      - state:/data/state

  # A real EC66 instead of the simulated arm: `docker compose --profile ec66 up --scale robot=0`, with
  # EC66_HOST the controller's address (remote mode, transparent transmission allowed; README, "A real EC66").
  robot-ec66:
    <<: *scancell
    profiles: ["ec66"]
    command: ["robot", "ec66", "--host", "${EC66_HOST:-192.168.1.200}", "--cell", "/secure/${CELL_ID:-cell1}/cell.yaml",
              "--zenoh", "/secure/${CELL_ID:-cell1}/robot.json5", "--replay-db", "/data/state/robot-${CELL_ID:-cell1}.sqlite3"]
    # it reaches the controller on the cell's network through the host's routing (outbound TCP from the
    # compose network), and the router by its compose name, as every component does
    volumes:
      - secure:/secure:ro
      - state:/data/state

  scanner:
    <<: *scancell
    command: ["sim", "scanner", "--cell", "/secure/${CELL_ID:-cell1}/cell.yaml", "--zenoh", "/secure/${CELL_ID:-cell1}/scanner.json5"]

  assembler:
    <<: *scancell
    command: ["sim", "assembler", "--cell", "/secure/${CELL_ID:-cell1}/cell.yaml", "--zenoh", "/secure/${CELL_ID:-cell1}/assembler.json5",
              "--out", "/data/clouds"]
    volumes:
      - secure:/secure:ro
      - clouds:/data/clouds

  recorder:
    <<: *scancell
    command: ["record", "--cell", "/secure/${CELL_ID:-cell1}/cell.yaml", "--zenoh", "/secure/${CELL_ID:-cell1}/recorder.json5",
              "--out", "/data/recordings"]
    volumes:
      - secure:/secure:ro
      - recordings:/data/recordings

  console:                           # the operator console: http://127.0.0.1:8080, accounts and passwords from `secure`
    <<: *scancell
    command: ["console", "--cell", "/secure/${CELL_ID:-cell1}/cell.yaml", "--zenoh", "/secure/${CELL_ID:-cell1}/operator.json5",
              "--listen", "0.0.0.0:8080", "--data", "/data/clouds", "--data", "/data/recordings",
              "--recordings", "/data/recordings"]
    ports: ["127.0.0.1:8080:8080"]
    volumes:
      - secure:/secure:ro
      - clouds:/data/clouds:ro
      - recordings:/data/recordings:ro

volumes:
  secure:
  clouds:
  recordings:
  state:
