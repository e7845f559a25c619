#!/bin/bash
# usage: scripts/export_bytes_check.sh TREE WORKDIR
# Builds two exports of one small simulated sequence with the CLI of the checkout TREE in a fresh
# data directory under WORKDIR (replaced when an earlier run made it) and prints the sha256 of every exported file, sorted:
# run it for two commits and diff the outputs (ADR 0009). Takes minutes on 2 cores.
set -euo pipefail
TREE=$1; W=$2
if [ -e "$W" ] && [ ! -f "$W/.export-check" ]; then
  echo "error: $W exists and was not made by this script; give a new folder" >&2; exit 2
fi
rm -rf "$W"; mkdir -p "$W"; touch "$W/.export-check"
export PYTHONPATH=$TREE ARBORIST_DATA_DIR=$W/data OMP_NUM_THREADS=1
A() { (cd "$TREE" && .venv/bin/python -c "from app.cli.main import main; main()" "$@"); }
A db upgrade > /dev/null
A simulate "$W/sim" --seed 4 --trees 8 --layout rows --frames 240 --stride 8 --no-drift --plot-size-m 16 --width 320 --height 180 --workers 1 > /dev/null
A ingest "$W/sim" --name walk > /dev/null
A fuse walk --max-range-m 6 > /dev/null
A cluster walk > /dev/null
A review walk --accept-proposed > /dev/null
A labels walk > /dev/null
A sparsify walk > /dev/null
A export walk --out exp-a --all-train > /dev/null
A export walk --out exp-b > /dev/null
cd "$W/data/exports" && find . -type f | sort | xargs sha256sum
