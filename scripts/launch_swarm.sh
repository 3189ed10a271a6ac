#!/usr/bin/env bash
# Start an etswarm run from a shell: the plant server and one agent process per robot.
#
#   scripts/launch_swarm.sh CONFIG [--mode lockstep|realtime] [--trigger KIND] [--tasks T] [--set KEY=VALUE ...]
#                              [--out DIR] [--port P]
#
# Waits for the processes, exits with the plant's status. Ctrl-C (or SIGTERM)
# stops every process it started; the plant still writes its run folder.
set -u
if [ $# -lt 1 ] || [ "$1" = "-h" ] || [ "$1" = "--help" ]; then
  sed -n '2,9p' "$0" | sed 's/^# \{0,1\}//'
  exit 2
fi
here="$(cd "$(dirname "$0")/.." && pwd)"
export PYTHONPATH="$here${PYTHONPATH:+:$PYTHONPATH}"
PY="${PYTHON:-python3}"

# the same plan (run id, ports, design quantities, commands) as `etswarm launch`
plan="$("$PY" -m etswarm.app.cli launch "$@" --print-plan)" || exit $?
eval "$plan"

pids=()
cleanup() { [ -n "${CRED_DIR:-}" ] && rm -rf "$CRED_DIR"; }   # the run's keys go with it
stop_all() {
  trap - INT TERM
  echo "launch_swarm: stopping run $RUN" >&2
  kill -TERM "$plant" 2>/dev/null          # the plant writes what it has and tells the agents
  for _ in $(seq 50); do kill -0 "$plant" 2>/dev/null || break; sleep 0.2; done
  for p in "${pids[@]}"; do kill -TERM "$p" 2>/dev/null; done
  sleep 0.5
  for p in "$plant" "${pids[@]}"; do kill -KILL "$p" 2>/dev/null; done
  wait 2>/dev/null
  [ ${#MERGE_CMD[@]} -gt 0 ] && "${MERGE_CMD[@]}"
  cleanup
  exit 130
}
trap stop_all INT TERM

echo "launch_swarm: run $RUN: plant on port $PORT, $N agents in $AGENT_PROCS processes; observers: ${CRED_DIR:+$CRED_DIR/observer/observer.json5, }$OBSERVE" >&2
"${PLANT_CMD[@]}" &
plant=$!
for i in $(seq 1 "$AGENT_PROCS"); do
  eval "cmd=(\"\${AGENT_CMD_$i[@]}\")"
  "${cmd[@]}" &
  pids+=($!)
done

wait "$plant"
status=$?
# agents leave by themselves when the plant ends; make sure within a few seconds
for _ in $(seq 25); do
  alive=0
  for p in "${pids[@]}"; do kill -0 "$p" 2>/dev/null && alive=1; done
  [ $alive -eq 0 ] && break
  sleep 0.2
done
for p in "${pids[@]}"; do kill -KILL "$p" 2>/dev/null; done
wait 2>/dev/null
# one recording from the per-process rerun parts
[ ${#MERGE_CMD[@]} -gt 0 ] && "${MERGE_CMD[@]}"
cleanup
exit $status
