#!/usr/bin/env bash
# The compose stack end to end, against a real Docker engine (run by .ci/run; skipped, saying
# why, when no engine answers): build the image, bring the stack up under a unique project name,
# wait for health, check that episodes run and EndEpisode rewards reach the agents, scale a
# class up and down and see the object table follow, `docker kill` an agent and see the world
# drop it and carry on, restart the registry and see no model version lost; then, when moto is
# installed (PyPI `moto[server]`), move the registry onto S3 with deploy/docker-compose.s3.yml
# (moto on the host, on the stack network's gateway) and see publications land in the bucket and
# survive a registry restart. Everything it made — containers, network, volume, image, the moto
# process — is removed on exit, also when a step fails. Every wait is bounded; the steps after the
# image build are bounded by STACK_TEST_TIMEOUT_S (default 600).
set -euo pipefail
cd "$(dirname "$0")/.."

if ! docker info > /dev/null 2>&1; then
    echo "SKIP deploy/test-stack.sh: no Docker engine answers (docker info failed)"
    exit 0
fi
if command -v docker-compose > /dev/null 2>&1; then
    compose_cmd=(docker-compose)
elif docker compose version > /dev/null 2>&1; then
    compose_cmd=(docker compose)
else
    echo "SKIP deploy/test-stack.sh: neither docker-compose nor the docker compose plugin is installed"
    exit 0
fi

project="paprltest$$"
tag="paprl-stack-test:$project"
free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
port="$(free_port)"
viewer_port="$(free_port)"
export PAPRL_IMAGE="$tag" PAPRL_ENV_PORT="$port" PAPRL_VIEWER_PORT="$viewer_port" PAPRL_EPISODE_INTERVAL_MS=20
compose() { "${compose_cmd[@]}" -p "$project" -f deploy/docker-compose.yml "$@"; }

cleanup() {
    local rc=$?
    if [ "$rc" -ne 0 ]; then
        echo "--- stack test failed (exit $rc); the last log lines of each service:"
        compose logs --tail 30 --no-color 2>&1 | tail -120 || true
    fi
    if [ -n "${MOTO_PID:-}" ]; then kill "$MOTO_PID" 2> /dev/null || true; fi
    compose down --volumes --remove-orphans --timeout 5 > /dev/null 2>&1 || true
    docker image rm -f "$tag" > /dev/null 2>&1 || true
    exit "$rc"
}
trap cleanup EXIT

step() { echo "== $*"; }
# (Under pipefail, `producer | grep -q` can fail when grep exits at its first match and the
# producer dies of SIGPIPE on a long log: the checks below let grep read everything.)
fail() { echo "FAIL: $*" >&2; exit 1; }
# wait_for SECONDS WHAT COMMAND…: polls COMMAND every half second until it succeeds.
wait_for() {
    local limit=$(($(date +%s) + $1)) what=$2
    shift 2
    until "$@" > /dev/null 2>&1; do
        if [ "$(date +%s)" -ge "$limit" ] || [ "$(date +%s)" -ge "$deadline" ]; then
            fail "timed out waiting for $what"
        fi
        sleep 0.5
    done
}

step "building the image $tag"
deploy/build-images.sh "$tag"
# The stack's own steps are bounded from here (a cold release build can take minutes before).
deadline=$(($(date +%s) + ${STACK_TEST_TIMEOUT_S:-600}))
paprl="target/release/paprl"
env_addr="127.0.0.1:$port"

objects() { "$paprl" objects --env "$env_addr" | tail -n +2; }
object_count() { objects | grep -c . || true; }
count_is() { [ "$(object_count)" = "$1" ]; }
class_count_is() { [ "$(objects | awk -v c="$1" '$2 == c' | grep -c . || true)" = "$2" ]; }
healthy() { [ "$(docker inspect -f '{{.State.Health.Status}}' "$(compose ps -q "$1" | head -1)")" = healthy ]; }
container_of() { compose ps -q "$1" | sed -n "${2:-1}p"; }
episodes() { compose logs --no-color env 2>/dev/null | grep -c ' episode ' || true; }
more_episodes_than() { [ "$(episodes)" -gt "$1" ]; }
# versions_kept BEFORE AFTER LABEL: versions only grow; every (class, kind) listed before a
# restart is there after it with at least its version.
versions_kept() {
    local class kind version got
    while read -r class kind version _; do
        got="$(echo "$2" | awk -v c="$class" -v k="$kind" '$1 == c && $2 == k { print $3 }')"
        [ -n "$got" ] && [ "$got" -ge "$version" ] || fail "$3: $class $kind: version $version before the restart, '$got' after"
    done <<< "$1"
}
models() { docker exec "$(container_of registry)" paprl models --registry 127.0.0.1:50052 | tail -n +2 | sort; }

step "docker-compose up (project $project, env on $env_addr)"
compose up -d
wait_for 90 "the registry to be healthy" healthy registry
wait_for 90 "the env to be healthy" healthy env
wait_for 120 "three objects to join (2 rotating walls, 1 arc wall)" count_is 3
class_count_is rotating-wall 2 || fail "expected 2 rotating walls: $(objects)"
class_count_is arc-wall 1 || fail "expected 1 arc wall: $(objects)"

step "the live viewer answers on the published port"
viewer_has() { python3 -c "import sys, urllib.request; sys.exit(0 if sys.argv[2] in urllib.request.urlopen(sys.argv[1], timeout=5).read().decode() else 1)" "$@"; }
wait_for 60 "the viewer's page" viewer_has "http://127.0.0.1:$viewer_port/" '<canvas id="world"'
wait_for 60 "the viewer's scene" viewer_has "http://127.0.0.1:$viewer_port/scene.json" '"name":"playground"'

step "episodes run, and EndEpisode rewards reach the agents"
wait_for 120 "20 episodes in the env's log" more_episodes_than 20
ended_positive() {
    docker exec "$(container_of arc-wall)" paprl describe 127.0.0.1:50060 | awk '/episodes ended/ { exit !($3 > 0) }'
}
wait_for 120 "the arc wall's agent to receive an EndEpisode" ended_positive

step "objects publish; scale rotating-wall to 3: a fourth object joins and inherits"
have_models() { [ -n "$(models)" ]; }
wall_models() { models | awk '$1 == "rotating-wall" && $2 == "reward"' | grep . > /dev/null; }
wait_for 180 "a published rotating-wall reward model in the registry" wall_models
compose up -d --no-recreate --scale rotating-wall=3 rotating-wall
wait_for 120 "a fourth object" count_is 4
class_count_is rotating-wall 3 || fail "expected 3 rotating walls: $(objects)"
third="$(compose ps -q rotating-wall | xargs docker inspect -f '{{.Created}} {{.Id}}' | sort | tail -1 | cut -d' ' -f2)"
inherited() { docker logs "$third" 2>&1 | grep 'inherited the class model' | grep 'kind=reward' > /dev/null; }
wait_for 60 "the newcomer's log to say which reward model version it inherited" inherited
docker logs "$third" 2>&1 | grep 'inherited the class model' | sed 's/^/   newcomer: /' | head -2

step "scale rotating-wall back to 2: the stopped container's object leaves"
compose up -d --no-recreate --scale rotating-wall=2 rotating-wall
wait_for 120 "the object table to drop to 3" count_is 3

step "a Python learner on the host (docs/python.md's agent) joins the running demo, acts, and leaves"
# PAPRL_PYTHON is an interpreter with the python/ package installed (.ci/run sets it up).
if [ -n "${PAPRL_PYTHON:-}" ] && "$PAPRL_PYTHON" -c 'import paprl' 2> /dev/null; then
    pydir="$(mktemp -d)"
    # The agent exactly as docs/python.md writes it, without its last line (run_agent), which
    # `python -m paprl.agent` stands for here.
    cat > "$pydir/my_module.py" << 'PY'
import numpy as np
import paprl

class Random(paprl.ObjectAgent):
    def __init__(self):
        self.rng = np.random.default_rng(0)

    def decide(self, observation):          # the ball is about to reach the object
        return self.action_box.sample(self.rng)

    def end_episode(self, end):             # optional: end.reward, end.post_state, ...
        pass
PY
    # It takes the slot the scaled-down container left, which the ball reaches now and then:
    # three episodes there, and it leaves by itself (sometimes within a second, too soon to be
    # seen in the object table: the evidence is its log and the env's episode lines).
    PYTHONPATH="$pydir" "$PAPRL_PYTHON" -m paprl.agent my_module:Random --env "$env_addr" --class rotating-wall \
        --episodes 3 > "$pydir/log" 2>&1 &
    py_pid=$!
    py_done() { ! kill -0 "$py_pid" 2> /dev/null; }
    wait_for 180 "the Python agent to act in 3 episodes and leave" py_done
    py_rc=0
    wait "$py_pid" || py_rc=$?
    [ "$py_rc" = 0 ] || fail "the Python agent exited with $py_rc: $(tail -5 "$pydir/log")"
    py_id="$(sed -n 's/.* object \([0-9]*\) (rotating-wall) joined .*/\1/p' "$pydir/log" | head -1)"
    [ -n "$py_id" ] || fail "the Python agent's log does not say it joined: $(tail -5 "$pydir/log")"
    grep -q ' 3 episodes ended' "$pydir/log" || fail "the Python agent did not end 3 episodes: $(tail -5 "$pydir/log")"
    played_with() { compose logs --no-color env 2> /dev/null | grep -E "[= ]$1:rotating-wall:" > /dev/null; }
    played_with "$py_id" || fail "the env's log shows no episode with object $py_id"
    wait_for 60 "the Python agent's object to be gone" class_count_is rotating-wall 2
    echo "   $(grep -c . "$pydir/log") log lines; last: $(tail -1 "$pydir/log")"
    rm -rf "$pydir"
else
    echo "   SKIP: PAPRL_PYTHON does not name an interpreter with the python/ package (.ci/run sets it)"
fi

step "docker kill the arc wall's container: the world drops the object and carries on"
docker kill "$(container_of arc-wall)" > /dev/null
wait_for 120 "the killed object to be removed" class_count_is arc-wall 0
before=$(episodes)
wait_for 60 "episodes after the kill" more_episodes_than "$((before + 5))"

step "restart the registry: no model version lost"
wait_for 60 "models in the registry" have_models
saved="$(models)"
compose restart registry > /dev/null
wait_for 90 "the registry to be healthy again" healthy registry
versions_kept "$saved" "$(models)" "volume"

step "restart the env (SIGTERM): it tells the agents it is stopping; they rejoin when it is back"
compose restart env > /dev/null
wait_for 90 "the env to be healthy again" healthy env
wait_for 60 "both rotating walls to rejoin the restarted env" class_count_is rotating-wall 2
before=$(episodes)
wait_for 60 "episodes after the restart" more_episodes_than "$((before + 5))"

step "docker kill the env and start it again: agents see by heartbeat that it restarted, and rejoin"
docker kill "$(container_of env)" > /dev/null
compose start env > /dev/null
wait_for 90 "the env to be healthy again" healthy env
wait_for 60 "both rotating walls to rejoin the env that crashed" class_count_is rotating-wall 2
before=$(episodes)
wait_for 60 "episodes after the crash" more_episodes_than "$((before + 5))"

step "the registry on S3 (deploy/docker-compose.s3.yml)"
if python3 -c 'import moto.server, boto3' 2> /dev/null; then
    gateway="$(docker network inspect "${project}_default" -f '{{(index .IPAM.Config 0).Gateway}}')"
    bucket=paprl-stack-test
    moto_log="$(mktemp)"
    coproc MOTO { exec python3 deploy/s3/moto-server.py "$bucket" --host "$gateway" --until-stdin-closes 2> "$moto_log"; }
    read -r -t 60 ready s3addr <&"${MOTO[0]}" || fail "moto did not start: $(tail -5 "$moto_log")"
    [ "$ready" = READY ] || fail "moto said '$ready $s3addr'"
    echo "   moto on $s3addr (the stack network's gateway)"
    export PAPRL_S3_ENDPOINT="http://$s3addr" PAPRL_S3_BUCKET="$bucket"
    compose -f deploy/docker-compose.s3.yml up -d --no-deps registry
    wait_for 90 "the registry on S3 to be healthy" healthy registry
    docker logs "$(container_of registry)" 2>&1 | grep "store=s3://$bucket/registry" > /dev/null ||
        fail "the registry's log does not name the bucket: $(docker logs "$(container_of registry)" 2>&1 | tail -3)"
    wait_for 180 "a rotating-wall reward model published to the registry on S3" wall_models
    in_bucket() {
        python3 - "$PAPRL_S3_ENDPOINT" "$bucket" << 'PY'
import sys, boto3
s3 = boto3.client("s3", endpoint_url=sys.argv[1], region_name="us-east-1",
                  aws_access_key_id="test", aws_secret_access_key="test")
keys = [o["Key"] for o in s3.list_objects_v2(Bucket=sys.argv[2]).get("Contents", [])]
print(sum(k.startswith("registry/models/") and k.endswith(".safetensors") for k in keys))
PY
    }
    saved="$(models)"
    stored="$(in_bucket)"
    [ "$stored" -ge 1 ] || fail "no model files in the bucket"
    echo "   $stored model files in s3://$bucket/registry"
    compose -f deploy/docker-compose.s3.yml restart registry > /dev/null
    wait_for 90 "the registry on S3 to be healthy again" healthy registry
    versions_kept "$saved" "$(models)" "S3"
    [ "$(in_bucket)" -ge "$stored" ] || fail "the bucket lost model files across the registry restart"
else
    echo "   SKIP: python3 with moto[server] not found (pip install 'moto[server]'; .ci/run does)"
fi

step "stack test passed ($(($(date +%s) - deadline + ${STACK_TEST_TIMEOUT_S:-600})) s after the image build)"
