# An override that keeps the registry's models in an S3 bucket instead of the named volume:
#
#   docker-compose -f deploy/docker-compose.yml -f deploy/docker-compose.s3.yml up -d
#
# It adds `s3`, moto's S3 server (image PAPRL_S3_IMAGE, default motoserver/moto, pulled from
# Docker Hub; deploy/s3/moto-server.py makes the bucket), and points the registry at
# s3://PAPRL_S3_BUCKET/registry through the usual AWS_* variables. To use a real bucket or another
# S3-compatible server instead, set PAPRL_S3_ENDPOINT (and AWS_ACCESS_KEY_ID /
# AWS_SECRET_ACCESS_KEY) and start the services without `s3`:
#
#   PAPRL_S3_ENDPOINT=http://10.0.0.5:9000 docker-compose -f deploy/docker-compose.yml \
#       -f deploy/docker-compose.s3.yml up -d registry env rotating-wall arc-wall
#
# moto keeps objects in memory: restarting `s3` empties the bucket; restarting the registry
# keeps every version. Same file-format rules as docker-compose.yml (2.4; 1.29 and v2 alike).
version: "2.4"

services:
  s3:
    image: ${PAPRL_S3_IMAGE:-motoserver/moto:latest}
    entrypoint: ["python3", "/moto-server.py", "${PAPRL_S3_BUCKET:-paprl-models}", "--host", "0.0.0.0", "--port", "5000"]
    volumes:
      - ./s3/moto-server.py:/moto-server.py:ro

  registry:
    environment:
      PAPRL_STORE: s3://${PAPRL_S3_BUCKET:-paprl-models}/registry
      AWS_ENDPOINT_URL: ${PAPRL_S3_ENDPOINT:-http://s3:5000}
      AWS_ALLOW_HTTP: "true"
      AWS_REGION: ${AWS_REGION:-us-east-1}
      AWS_ACCESS_KEY_ID: ${AWS_ACCESS_KEY_ID:-test}
      AWS_SECRET_ACCESS_KEY: ${AWS_SECRET_ACCESS_KEY:-test}
    # The registry reads the bucket's index when it starts and exits if the bucket does not
    # answer; it is restarted until the bucket does.
    restart: on-failure
