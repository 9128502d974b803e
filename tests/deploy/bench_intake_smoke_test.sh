#!/usr/bin/env bash
# `viper bench intake` in miniature (2 actors for 1 s, 2 watchers): the learner process accepts
# every episode, both watchers receive one whole Mistral-7B-sized version, and both raw fan-outs
# deliver the same bytes. Behaviour only: the figures themselves are for the benchmark's own runs.
# Usage: bench_intake_smoke_test.sh VIPER_BINARY
set -euo pipefail
out=$("$1" bench intake --actors 2 --watchers 2 --seconds 1 --watcher-processes 2 --json)
python3 - "$out" <<'PY'
import json, sys
d = json.loads(sys.argv[1])
intake, = d["intake"]
assert intake["actors"] == 2 and intake["episodes_accepted"] > 0 and intake["calls_failed"] == 0, intake
assert intake["submit_p50_ms"] <= intake["submit_p99_ms"], intake
assert d["lora_parameters"] == 27262976, d["lora_parameters"]  # r 32 on q, k, v, o of 32 layers
row, = d["broadcast"]
wire = d["wire_bytes_per_version"]
assert row["grpc"]["watcher_processes"] == 2 and row["grpc"]["wire_bytes_per_watcher"] == wire, row
for raw in ("raw_tcp", "raw_tcp_cached_buffer"):
    assert row[raw]["bytes_per_watcher"] == wire, (raw, row[raw])
assert row["grpc"]["gbit_per_s"] > 0 and 0 < row["fraction_of_raw"], row
print(f"bench_intake_smoke_test: {intake['episodes_accepted']} episodes accepted from 2 actors; "
      f"a {wire}-byte version to 2 watchers in {row['grpc']['seconds']:.2f} s, {row['fraction_of_raw']:.2f} of raw TCP")
PY
