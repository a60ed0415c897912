# One annotation server with its SQLite ledger on a volume, and two learners that buy labels from it
# over gRPC. Usage: see docker/README.md. Run from the repository root or from docker/:
#   docker compose -f docker/compose.yaml up -d server
#
# Profile `replicas`: PostgreSQL, two server replicas sharing its ledger, and nginx in front of
# them on the same ports (gRPC 50051, HTTP 8080). Set STAGGER_ADMIN_KEY (every replica must have
# the same one) and STAGGER_PG_PASSWORD, then:
#   docker compose -f docker/compose.yaml --profile replicas up -d lb
# (start it instead of `server`: both publish the same host ports).
name: stagger

# Shared by the learners: one image, results on one volume, start once the server is healthy.
x-learner: &learner
  build:
    context: ..
    dockerfile: docker/Dockerfile.learner
  image: stagger-learner:local
  depends_on:
    server:
      condition: service_healthy
  volumes:
    - results:/out

services:
  server:
    build:
      context: ..
      dockerfile: docker/Dockerfile.server
    image: stagger-server:local
    environment:
      STAGGER_DATA_DIR: /data
      STAGGER_GRPC_ADDR: 0.0.0.0:50051
      STAGGER_HTTP_ADDR: 0.0.0.0:8080
      STAGGER_LOG: info
      # Uncomment to fix the admin key; otherwise one is generated at first start into /data/admin.key.
      # STAGGER_ADMIN_KEY: ${STAGGER_ADMIN_KEY}
    ports:
      - "127.0.0.1:50051:50051"
      - "127.0.0.1:8080:8080"
    volumes:
      - ledger:/data
    healthcheck:
      test: ["CMD", "curl", "-fsS", "http://127.0.0.1:8080/healthz"]
      interval: 5s
      timeout: 3s
      start_period: 5s
      retries: 5
    # Graceful shutdown finishes in-flight requests; give it time before SIGKILL.
    stop_grace_period: 30s
    restart: unless-stopped

  learner-stagger:
    <<: *learner
    command:
      - run
      - --algo
      - stagger
      - --env
      - cartpole
      - --server
      - http://server:50051
      - --api-key
      - ${STAGGER_API_KEY:-}
      - --budget
      - ${STAGGER_BUDGET:-2000}
      - --seed
      - "1"
      - --out
      - /out/stagger-seed1

  learner-warm-stagger:
    <<: *learner
    command:
      - run
      - --algo
      - warm-stagger
      - --env
      - cartpole
      - --server
      - http://server:50051
      - --api-key
      - ${STAGGER_API_KEY:-}
      - --budget
      - ${STAGGER_BUDGET:-2000}
      - --seed
      - "1"
      - --out
      - /out/warm-stagger-seed1

  # --- profile "replicas": one PostgreSQL ledger, two servers, one load balancer ---------------

  postgres:
    profiles: [replicas]
    image: postgres:15
    environment:
      POSTGRES_USER: stagger
      POSTGRES_DB: stagger
      POSTGRES_PASSWORD: ${STAGGER_PG_PASSWORD:?set STAGGER_PG_PASSWORD}
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U stagger -d stagger"]
      interval: 2s
      timeout: 3s
      retries: 30
    restart: unless-stopped

  server-a: &replica
    profiles: [replicas]
    image: stagger-server:local
    build:
      context: ..
      dockerfile: docker/Dockerfile.server
    depends_on:
      postgres:
        condition: service_healthy
    environment:
      STAGGER_LEDGER: postgres://stagger:${STAGGER_PG_PASSWORD:?set STAGGER_PG_PASSWORD}@postgres:5432/stagger
      # One admin key for all replicas (a generated one would differ per replica).
      STAGGER_ADMIN_KEY: ${STAGGER_ADMIN_KEY:?set STAGGER_ADMIN_KEY}
      STAGGER_DATA_DIR: /data
      STAGGER_GRPC_ADDR: 0.0.0.0:50051
      STAGGER_HTTP_ADDR: 0.0.0.0:8080
      STAGGER_LOG: info
    # Not published: clients go through `lb`.
    expose: ["50051", "8080"]
    healthcheck:
      test: ["CMD", "curl", "-fsS", "http://127.0.0.1:8080/healthz"]
      interval: 5s
      timeout: 3s
      start_period: 5s
      retries: 5
    stop_grace_period: 30s
    restart: unless-stopped

  server-b:
    <<: *replica

  lb:
    profiles: [replicas]
    image: nginx:1.27-alpine
    depends_on:
      server-a:
        condition: service_healthy
      server-b:
        condition: service_healthy
    volumes:
      - ./nginx.conf:/etc/nginx/nginx.conf:ro
    ports:
      - "127.0.0.1:50051:50051"
      - "127.0.0.1:8080:8080"
    restart: unless-stopped

volumes:
  # The replicas' ledger (profile `replicas`).
  pgdata: {}
  # The server's data directory: SQLite ledger (WAL) and generated admin key. Survives `down`
  # (not `down -v`), so a restarted server keeps every account, run and charge.
  ledger: {}
  # The learners' output directories.
  results: {}
