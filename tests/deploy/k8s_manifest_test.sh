#!/usr/bin/env bash
# The Kubernetes manifests (deploy/k8s/*.yaml): valid against the Kubernetes API's schema
# (kubernetes-validate --strict, the 1.37 schema), and what the deployment relies on:
#  - every container has readiness and liveness probes (and a startupProbe); the gRPC servers
#    (captioner, learner rank 0, env service) are probed with the native gRPC probe on the port
#    they serve; learner ranks > 0 by the exec probe, which is run here against fake
#    /proc/net/tcp{,6} tables and /proc/1/fd (exit 0 only for PID 1's established connection to
#    rank 0's store); actors by httpGet /metrics;
#  - the pods that run models (captioner, learner ranks, actors) request nvidia.com/gpu;
#  - a PodDisruptionBudget covers the captioner replicas, the learner ranks and the actors, and
#    none of them blocks every eviction;
#  - the manifests agree with configs/cluster-k8s.yaml (ports, host names, replicas) and, given
#    the viper binary, every `viper ...` command line in them uses flags that command has.
# Usage: tests/deploy/k8s_manifest_test.sh [path/to/viper]
#   KUBERNETES_VALIDATE: the validator (default .venv-deploy/bin/kubernetes-validate, which
#   scripts/install_deps.sh installs; its python also runs the checks, it has PyYAML).
set -euo pipefail
cd "$(dirname "$0")/../.."
VIPER=${1:-}
VALIDATE=${KUBERNETES_VALIDATE:-.venv-deploy/bin/kubernetes-validate}
K8S_VERSION=${K8S_VERSION:-1.37.0}
if [ ! -x "$VALIDATE" ]; then
  echo "k8s_manifest_test: no $VALIDATE: run scripts/install_deps.sh (or set KUBERNETES_VALIDATE)" >&2
  exit 1
fi
if [ -n "$VIPER" ] && [ ! -x "$VIPER" ]; then
  echo "k8s_manifest_test: no viper binary at $VIPER" >&2
  exit 1
fi
PYTHON=$(dirname "$VALIDATE")/python
[ -x "$PYTHON" ] || PYTHON=python3
manifests=(deploy/k8s/*.yaml)

echo "== kubernetes-validate --strict -k $K8S_VERSION ${manifests[*]}"
"$VALIDATE" --strict -k "$K8S_VERSION" "${manifests[@]}"

echo "== probes, GPUs, disruption budgets, agreement with configs/cluster-k8s.yaml"
"$PYTHON" - "$VIPER" configs/cluster-k8s.yaml "${manifests[@]}" <<'PY'
import os, re, shlex, subprocess, sys, tempfile
import yaml

viper, config_path, paths = sys.argv[1], sys.argv[2], sys.argv[3:]
errors = []
def check(ok, what):
    if not ok:
        errors.append(what)
    return ok

docs = []
for p in paths:
    with open(p) as f:
        docs += [(p, d) for d in yaml.safe_load_all(f) if d]
config = yaml.safe_load(open(config_path))
by_kind = {}
for p, d in docs:
    by_kind.setdefault(d["kind"], []).append(d)

WORKLOADS = ("Deployment", "StatefulSet", "DaemonSet", "Job")
workloads = [d for p, d in docs if d["kind"] in WORKLOADS]
check(workloads, "no workloads in the manifests")

def command_line(c):
    return " ".join(c.get("command", []) + c.get("args", []))

def viper_invocations(line):
    """Each `viper <words> --flags...` in a container's shell line: (subcommand words, flags)."""
    out = []
    for m in re.finditer(r"\bexec viper ([^&|;]*)", line):
        words = shlex.split(m.group(1).replace("${HOSTNAME##*-}", "0"))
        sub = []
        for w in words:
            if w.startswith("-"):
                break
            sub.append(w)
        flags = [w.split("=")[0] for w in words if w.startswith("--")]
        out.append((sub, flags, words))
    return out

def flag_value(words, flag):
    for i, w in enumerate(words):
        if w == flag and i + 1 < len(words):
            return words[i + 1]
    return None

def matches(selector, labels):
    return all(labels.get(k) == v for k, v in selector.items())

# The exec probe of the learner ranks > 0, run against fake /proc/net/tcp{,6} tables and a fake
# /proc/1/fd whose socket fds have the given inodes.
def run_exec_probe(cmd, tcp, tcp6, inodes):
    with tempfile.TemporaryDirectory() as d:
        open(os.path.join(d, "tcp"), "w").write(tcp)
        open(os.path.join(d, "tcp6"), "w").write(tcp6)
        os.mkdir(os.path.join(d, "fd"))
        os.symlink("/dev/null", os.path.join(d, "fd", "0"))
        for i, inode in enumerate(inodes):
            os.symlink(f"socket:[{inode}]", os.path.join(d, "fd", str(3 + i)))
        cmd = [a.replace("/proc/net/", d + "/").replace("/proc/1/fd", d + "/fd") for a in cmd]
        return subprocess.run(cmd).returncode

HEADER = "  sl  local_address rem_address   st tx_queue rx_queue tr tm->when retrnsmt   uid  timeout inode\n"
def tcp_row(local, remote, state, inode):
    return f"   0: {local} {remote} {state} 00000000:00000000 00:00000000 00000000     0        0 {inode} 1 0 10 0 0 10 0\n"

learner_port = config["learner"]["port"]
store_port = learner_port + 1
gpu_roles = {"captioner serve", "learner ppo", "actor"}
seen_roles = set()
pods = []  # (workload, labels, replicas)

for w in workloads:
    name = w["metadata"]["name"]
    tmpl = w["spec"]["template"]
    labels = tmpl["metadata"].get("labels", {})
    pods.append((w, labels))
    for c in tmpl["spec"]["containers"]:
        where = f"{w['kind']}/{name} container {c['name']}"
        for probe in ("readinessProbe", "livenessProbe", "startupProbe"):
            check(probe in c, f"{where}: no {probe}")
        invocations = viper_invocations(command_line(c))
        check(invocations, f"{where}: runs no `exec viper ...`")
        for sub, flags, words in invocations:
            role = " ".join(sub)
            seen_roles.add(role)
            probes = {k: c.get(k, {}) for k in ("readinessProbe", "livenessProbe", "startupProbe")}
            grpc_port = None
            if role == "captioner serve":
                grpc_port = int(flag_value(words, "--port"))
                check(grpc_port == config["captioner"]["port"],
                      f"{where}: --port {grpc_port} is not captioner.port {config['captioner']['port']}")
                check(flag_value(words, "--address") == "0.0.0.0", f"{where}: not --address 0.0.0.0")
            elif role == "env serve":
                grpc_port = int(flag_value(words, "--port"))
                check(flag_value(words, "--address") == "0.0.0.0", f"{where}: not --address 0.0.0.0")
            elif role == "learner ppo":
                ordinals = w["spec"].get("ordinals", {}).get("start", 0)
                if ordinals == 0:
                    check(w["spec"].get("replicas") == 1, f"{where}: rank 0's StatefulSet must have 1 replica")
                    grpc_port = learner_port
                    check(f"{name}-0.{w['spec']['serviceName']}" == config["learner"]["host"],
                          f"{where}: pod 0 is not learner.host {config['learner']['host']}")
                else:
                    check(w["spec"].get("replicas") == config["learner"]["ranks"] - 1,
                          f"{where}: replicas != learner.ranks - 1")
                    for k, p in probes.items():
                        if not check("exec" in p, f"{where}: {k} of a rank > 0 is not the exec probe"):
                            continue
                        cmd = p["exec"]["command"]
                        hexport = f"{store_port:04X}"
                        joined = tcp_row("0A000105:9C40", f"0A000104:{hexport}", "01", 4711)
                        joined6 = tcp_row("0000000000000000FFFF00000501000A:9C40",
                                          f"0000000000000000FFFF00000401000A:{hexport}", "01", 4711)
                        other = tcp_row("0A000105:9C41", "0A000104:1F90", "01", 4712)
                        listening = tcp_row(f"00000000:{hexport}", "00000000:0000", "0A", 4713)
                        cases = [  # (tcp, tcp6, PID 1's socket inodes, passes?, what)
                            (HEADER + other + joined, HEADER, [4712, 4711], True, "its connection to the store"),
                            (HEADER, HEADER + joined6, [4711], True, "its connection to the store in tcp6"),
                            (HEADER + other + listening, HEADER, [4712, 4713], False, "no connection to the store"),
                            (HEADER + joined, HEADER, [4712], False, "another process's connection to the store"),
                            (HEADER + joined.replace(" 01 ", " 08 "), HEADER, [4711], False, "a closing connection"),
                        ]
                        for tcp, tcp6, inodes, passes, what in cases:
                            rc = run_exec_probe(cmd, tcp, tcp6, inodes)
                            check((rc == 0) == passes,
                                  f"{where}: {k} exits {rc} with {what} (store port {store_port})")
            elif role == "actor":
                check(int(flag_value(words, "--metrics-port")) == config["actors"]["metrics_port_base"],
                      f"{where}: --metrics-port is not actors.metrics_port_base")
                check(w["spec"].get("replicas") == config["actors"]["count"], f"{where}: replicas != actors.count")
                for k, p in probes.items():
                    check(p.get("httpGet", {}).get("path") == "/metrics", f"{where}: {k} is not httpGet /metrics")
            if grpc_port is not None:
                for k, p in probes.items():
                    check(p.get("grpc", {}).get("port") == grpc_port,
                          f"{where}: {k} is not a gRPC probe on the served port {grpc_port}")
                ports = [p["containerPort"] for p in c.get("ports", [])]
                check(grpc_port in ports, f"{where}: port {grpc_port} not among the container's ports")
            res = c.get("resources", {})
            gpus = res.get("limits", {}).get("nvidia.com/gpu")
            if role in gpu_roles:
                check(gpus is not None and int(gpus) >= 1, f"{where}: no nvidia.com/gpu limit")
                req = res.get("requests", {}).get("nvidia.com/gpu")
                check(req is None or req == gpus, f"{where}: nvidia.com/gpu request != limit")
            if viper and role:
                help_text = subprocess.run([viper] + sub + ["--help"], capture_output=True, text=True).stdout
                for f in flags:
                    check(re.search(rf"^\s*{re.escape(f)}(?=\s)", help_text, re.M),
                          f"{where}: `viper {role}` has no flag {f}")

for role in ("captioner serve", "learner ppo", "actor"):
    check(role in seen_roles, f"no workload runs `viper {role}`")

# Disruption budgets: captioner replicas, learner ranks, actors.
pdbs = by_kind.get("PodDisruptionBudget", [])
for app in ("viper-captioner", "viper-learner", "viper-actor"):
    covering = [b for b in pdbs if matches(b["spec"]["selector"]["matchLabels"], {"app": app})]
    if not check(covering, f"no PodDisruptionBudget for app={app}"):
        continue
    b = covering[0]["spec"]
    selected = [(w, l) for w, l in pods if matches(covering[0]["spec"]["selector"]["matchLabels"], l)]
    check(selected, f"PodDisruptionBudget {covering[0]['metadata']['name']} selects no pods")
    total = sum(w["spec"].get("replicas", 1) for w, _ in selected)
    if "maxUnavailable" in b:
        v = b["maxUnavailable"]
        allowed = int(str(v).rstrip("%")) * total // 100 if str(v).endswith("%") else int(v)
    else:
        v = b["minAvailable"]
        need = -(-int(str(v).rstrip("%")) * total // 100) if str(v).endswith("%") else int(v)
        allowed = total - need
    check(allowed >= 1, f"PodDisruptionBudget for {app} allows no eviction of its {total} pods (blocks drains)")
    check(b.get("unhealthyPodEvictionPolicy") == "AlwaysAllow",
          f"PodDisruptionBudget for {app}: a crash-looping pod would block drains")
    if app == "viper-captioner":
        check(total >= 2, "a PodDisruptionBudget over a single captioner replica protects nothing")

# Services: the names the run config uses resolve.
services = {s["metadata"]["name"]: s for s in by_kind.get("Service", [])}
check(config["captioner"]["host"] in services, f"no Service {config['captioner']['host']} (captioner.host)")
learner_service = config["learner"]["host"].split(".")[1]
if check(learner_service in services, f"no Service {learner_service} (learner.host)"):
    s = services[learner_service]["spec"]
    check(s.get("clusterIP") == "None", "the learner Service must be headless (per-rank names)")
    check(s.get("publishNotReadyAddresses") is True,
          "the learner Service must publish not-ready addresses: rank 0 turns ready only after "
          "ranks > 0 reach its store by name")
    check({store_port, learner_port} <= {p["port"] for p in s["ports"]}, "the learner Service lacks its ports")
check(config["run"].get("bind") == "0.0.0.0", "configs/cluster-k8s.yaml: run.bind is not 0.0.0.0")
for w in workloads:
    sn = w["spec"].get("serviceName")
    if sn:
        check(sn in services, f"StatefulSet {w['metadata']['name']}: no Service {sn}")

if errors:
    print("\n".join("FAIL: " + e for e in errors))
    sys.exit(1)
print(f"ok: {len(workloads)} workloads, {len(pdbs)} disruption budgets, {len(services)} services checked")
PY
echo "k8s_manifest_test: passed"
