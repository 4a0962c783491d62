# cagenet behind one port: N API replicas (each with its uvicorn workers) share one model_store volume,
# nginx spreads requests over them, and the live 3-D viewer follows their results.
# Run: docker compose -f docker/compose.yaml up --scale api=3
name: cagenet

services:
  api:
    build:
      context: ..
      dockerfile: Dockerfile
    image: cagenet:latest
    command: ["serve"]
    environment:
      CAGENET_HOST: 0.0.0.0
      CAGENET_PORT: "8000"
      CAGENET_WORKERS: "2"
      CAGENET_STORE: /srv/cagenet/model_store
      # results are shared by the replicas through this folder, so any replica answers GET /v1/cages/{id}
      CAGENET_RESULTS_DIR: /srv/cagenet/results
      # required: compose stops with this message when it is unset or empty (the service would refuse
      # an empty token at start, and open writes behind a shared port are not what a cell wants)
      CAGENET_API_TOKEN: ${CAGENET_API_TOKEN:?set CAGENET_API_TOKEN, the bearer token for writes}
    volumes:
      - models:/srv/cagenet/model_store
      - results:/srv/cagenet/results
    deploy:
      replicas: 2
    restart: unless-stopped

  proxy:
    image: nginx:1.27-alpine
    depends_on:
      - api
    ports:
      - "127.0.0.1:8000:8000"
    volumes:
      - ./nginx.conf:/etc/nginx/nginx.conf:ro
    restart: unless-stopped

  viewer:
    image: cagenet:latest
    depends_on:
      - api
    # the live 3-D view follows the results the API replicas write to the shared folder
    command: ["viewer", "--host", "0.0.0.0", "--port", "8080"]
    environment:
      CAGENET_STORE: /srv/cagenet/model_store
      CAGENET_RESULTS_DIR: /srv/cagenet/results
    volumes:
      - models:/srv/cagenet/model_store:ro
      - results:/srv/cagenet/results:ro
    ports:
      - "127.0.0.1:8080:8080"
    restart: unless-stopped

volumes:
  models:
  results:
