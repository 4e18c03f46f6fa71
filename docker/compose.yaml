# A local meps-dist cluster: one head and two worker nodes, all from docker/Dockerfile, with Ray's
# token authentication on (docs/cluster.md). The token is a compose secret read from the
# host's ~/.ray/auth_token (never from this repository), so the host's `ray job submit` finds it too:
#   RAY_AUTH_MODE=token ray get-auth-token --generate > /dev/null      # once: makes ~/.ray/auth_token
#   docker compose -f docker/compose.yaml up -d --build
#   RAY_AUTH_MODE=token ray job submit --address http://127.0.0.1:8265 --working-dir . -- \
#       meps-dist train --algo meps --env HalfCheetah-v5 --preset paper --executor ray --workers 6 --logdir /runs/hc-meps-1
#   docker compose -f docker/compose.yaml down
# The driver runs on the head, so results land in /runs there: ./runs beside this file.
# NOTE: not run on the project's development machines (no Docker engine there).
x-node: &node
  image: meps-dist:0.1.0
  shm_size: 2gb  # Ray's object store lives in /dev/shm
  environment:
    RAY_worker_niceness: "0"
    RAY_AUTH_MODE: token
    RAY_AUTH_TOKEN_PATH: /run/secrets/ray_auth_token
  secrets: [ray_auth_token]

services:
  head:
    <<: *node
    build:
      context: ..
      dockerfile: docker/Dockerfile
    command: ["ray", "start", "--head", "--port=6379", "--dashboard-host=0.0.0.0", "--num-cpus=2", "--block"]
    ports:
      - "127.0.0.1:8265:8265"
    volumes:
      - ./runs:/runs

  worker-1:
    <<: *node
    command: ["ray", "start", "--address=head:6379", "--num-cpus=2", "--block"]
    depends_on: [head]

  worker-2:
    <<: *node
    command: ["ray", "start", "--address=head:6379", "--num-cpus=2", "--block"]
    depends_on: [head]

secrets:
  ray_auth_token:
    file: ${HOME}/.ray/auth_token
