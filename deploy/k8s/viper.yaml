# VIPER-RL on Kubernetes, all from the image of deploy/Dockerfile (the CUDA image: the torch
# wheel's CUDA 13 libraries are inside; the node's NVIDIA device plugin provides the driver):
#   - the captioning service: 2 replicas behind one headless name (the actors' caption channel
#     balances round robin over every address the name resolves to);
#   - learner rank 0 (StatefulSet viper-learner, 1 pod: LearnerService and the c10d store) and
#     ranks 1..R-1 (StatefulSet viper-learner-follower, ordinals from 1: rank = ordinal);
#   - N actors (StatefulSet viper-actor, index = ordinal).
# A PodDisruptionBudget for each of the three; deploy/k8s/env-service.yaml adds an EnvService.
#   kubectl create secret generic viper-auth --from-literal=token="$(openssl rand -hex 32)"
#   kubectl create configmap viper-run --from-file=run.yaml=configs/cluster-k8s.yaml
#   kubectl apply -f deploy/k8s/viper.yaml
# Volumes: `viper-models` (read-only: the policy base/adapter and the captioner folders, e.g. a real
# Mistral-7B + Florence-2 or the embedded tiny ones) and `viper-runs` (ReadWriteMany: rank 0 writes
# the WAL, checkpoints, ledger and metrics CSV; every rank resumes from its checkpoints).
# Keep viper-learner-follower's replicas = learner.ranks - 1 and viper-actor's = actors.count.
# The GPUs are used when the run config says so: policy.device: cuda and learner.backend: nccl
# (configs/cluster-k8s.yaml runs on CPU as shipped); the captioner's --device cuda is below.
#
# Probes (deploy/README.md, "Probes"): every gRPC server (captioner, learner rank 0, env service)
# serves grpc.health.v1.Health on its own port, plaintext and without the bearer token, so the
# kubelet's native gRPC probe checks it. A startupProbe gives model loading, the ranks'
# rendezvous and the resume from a checkpoint up to 15 minutes before liveness counts. Learner
# ranks > 0 listen on nothing: their probe is an exec that finds their TCP connection to rank 0's
# c10d store (learner.port + 1 = 50071, hex C397) established. Actors serve only /metrics.
apiVersion: v1
kind: Service
metadata:
  name: viper-captioner
spec:
  clusterIP: None                 # one address per ready replica: the actors balance over them
  selector: {app: viper-captioner}
  ports:
    - {name: grpc, port: 50071, targetPort: 50071}
    - {name: metrics, port: 9461, targetPort: 9461}
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: viper-captioner
spec:
  replicas: 2
  selector:
    matchLabels: {app: viper-captioner}
  strategy:
    type: RollingUpdate
    rollingUpdate: {maxUnavailable: 0, maxSurge: 1}
  template:
    metadata:
      labels: {app: viper-captioner}
      annotations: {prometheus.io/scrape: "true", prometheus.io/port: "9461"}
    spec:
      terminationGracePeriodSeconds: 30   # SIGTERM: finishes in-flight batches, then exits
      tolerations:
        - {key: nvidia.com/gpu, operator: Exists, effect: NoSchedule}
      containers:
        - name: captioner
          image: viper-rl:latest
          command: ["/bin/sh", "-c"]
          args:
            - printf %s "$VIPER_AUTH_TOKEN" > /tmp/token &&
              exec viper captioner serve --model /models/captioner --device cuda
              --address 0.0.0.0 --port 50071 --metrics-address 0.0.0.0:9461
              --max-batch 16 --max-wait-ms 5 --auth-token-file /tmp/token
          env:
            - name: VIPER_AUTH_TOKEN
              valueFrom: {secretKeyRef: {name: viper-auth, key: token}}
          ports:
            - {name: grpc, containerPort: 50071}
            - {name: metrics, containerPort: 9461}
          startupProbe:
            grpc: {port: 50071}
            periodSeconds: 10
            failureThreshold: 90
          readinessProbe:
            grpc: {port: 50071}
            periodSeconds: 10
            timeoutSeconds: 5
            failureThreshold: 3
          livenessProbe:
            grpc: {port: 50071}
            periodSeconds: 20
            timeoutSeconds: 10
            failureThreshold: 6
          volumeMounts: [{name: models, mountPath: /models, readOnly: true}]
          resources:
            requests: {cpu: "4", memory: 8Gi, nvidia.com/gpu: 1}
            limits: {nvidia.com/gpu: 1}
      volumes:
        - name: models
          persistentVolumeClaim: {claimName: viper-models, readOnly: true}
---
# Losing every replica at once stalls every actor (no captions): evict one at a time.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: viper-captioner
spec:
  maxUnavailable: 1
  unhealthyPodEvictionPolicy: AlwaysAllow
  selector:
    matchLabels: {app: viper-captioner}
---
# Headless: stable names viper-learner-<rank>.viper-learner for the actors and the c10d store.
# publishNotReadyAddresses: rank 0 serves gRPC (and turns ready) only after ranks 1..R-1 have
# joined its store by this name, so the name must resolve before rank 0 is ready.
apiVersion: v1
kind: Service
metadata:
  name: viper-learner
spec:
  clusterIP: None
  publishNotReadyAddresses: true
  selector: {app: viper-learner}
  ports:
    - {name: grpc, port: 50070}
    - {name: store, port: 50071}
    - {name: metrics, port: 9470}
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: viper-learner
spec:
  serviceName: viper-learner
  replicas: 1                     # rank 0 only: viper-learner-0
  selector:
    matchLabels: {app: viper-learner, role: rank0}
  template:
    metadata:
      labels: {app: viper-learner, role: rank0}
      annotations: {prometheus.io/scrape: "true", prometheus.io/port: "9470"}
    spec:
      terminationGracePeriodSeconds: 180   # SIGTERM writes a checkpoint before exiting
      tolerations:
        - {key: nvidia.com/gpu, operator: Exists, effect: NoSchedule}
      containers:
        - name: learner
          image: viper-rl:latest
          command: ["/bin/sh", "-c"]
          args: ['exec viper learner ppo --config /etc/viper/run.yaml --rank "${HOSTNAME##*-}"']
          env:
            - name: VIPER_AUTH_TOKEN
              valueFrom: {secretKeyRef: {name: viper-auth, key: token}}
          ports:
            - {name: grpc, containerPort: 50070}
            - {name: store, containerPort: 50071}
            - {name: metrics, containerPort: 9470}
          # LearnerService's port; it opens after the model load, the rendezvous with ranks
          # 1..R-1 and the resume, hence the long startupProbe.
          startupProbe:
            grpc: {port: 50070}
            periodSeconds: 10
            failureThreshold: 90
          readinessProbe:
            grpc: {port: 50070}
            periodSeconds: 10
            timeoutSeconds: 5
            failureThreshold: 3
          livenessProbe:
            grpc: {port: 50070}
            periodSeconds: 20
            timeoutSeconds: 10
            failureThreshold: 6
          volumeMounts:
            - {name: config, mountPath: /etc/viper}
            - {name: models, mountPath: /models, readOnly: true}
            - {name: runs, mountPath: /var/lib/viper/runs}
          resources:
            requests: {cpu: "8", memory: 32Gi, nvidia.com/gpu: 1}
            limits: {nvidia.com/gpu: 1}
      volumes:
        - name: config
          configMap: {name: viper-run}
        - name: models
          persistentVolumeClaim: {claimName: viper-models, readOnly: true}
        - name: runs
          persistentVolumeClaim: {claimName: viper-runs}
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: viper-learner-follower
spec:
  serviceName: viper-learner
  replicas: 1                     # = learner.ranks - 1
  ordinals: {start: 1}            # pods viper-learner-follower-1..R-1: the ordinal is the rank
  podManagementPolicy: Parallel   # the ranks rendezvous through rank 0's store
  selector:
    matchLabels: {app: viper-learner, role: follower}
  template:
    metadata:
      labels: {app: viper-learner, role: follower}
    spec:
      tolerations:
        - {key: nvidia.com/gpu, operator: Exists, effect: NoSchedule}
      containers:
        - name: learner
          image: viper-rl:latest
          command: ["/bin/sh", "-c"]
          args: ['exec viper learner ppo --config /etc/viper/run.yaml --rank "${HOSTNAME##*-}"']
          env:
            - name: VIPER_AUTH_TOKEN
              valueFrom: {secretKeyRef: {name: viper-auth, key: token}}
          # A rank > 0 serves nothing: it is healthy while its process (PID 1, viper) holds a
          # TCP connection to rank 0's c10d store (learner.port + 1 = 50071 = 0xC397), which it
          # opens when it joins and keeps for the run: the probe matches PID 1's socket inodes
          # against the pod's TCP tables. The rank exits by itself when rank 0 goes away
          # (Gloo's connection closes); the probes catch a rank that never joins or hangs
          # without its store.
          startupProbe:
            exec: &joined
              command:
                - /bin/sh
                - -c
                - >-
                  inodes=$(ls -l /proc/1/fd | sed -n 's/.* socket:\[\([0-9]*\)\]$/\1/p');
                  awk -v inodes="$inodes"
                  'BEGIN {n = split(inodes, a); for (i = 1; i <= n; i++) mine[a[i]] = 1}
                  FNR > 1 && $4 == "01" && $3 ~ /:C397$/ && ($10 in mine) {up = 1}
                  END {exit !up}' /proc/net/tcp /proc/net/tcp6
            periodSeconds: 10
            failureThreshold: 90
          readinessProbe:
            exec: *joined
            periodSeconds: 10
            failureThreshold: 3
          livenessProbe:
            exec: *joined
            periodSeconds: 20
            failureThreshold: 6
          volumeMounts:
            - {name: config, mountPath: /etc/viper}
            - {name: models, mountPath: /models, readOnly: true}
            - {name: runs, mountPath: /var/lib/viper/runs}
          resources:
            requests: {cpu: "8", memory: 32Gi, nvidia.com/gpu: 1}
            limits: {nvidia.com/gpu: 1}
      volumes:
        - name: config
          configMap: {name: viper-run}
        - name: models
          persistentVolumeClaim: {claimName: viper-models, readOnly: true}
        - name: runs
          persistentVolumeClaim: {claimName: viper-runs}
---
# The ranks train as one: losing any stops the update and every rank resumes from rank 0's
# newest checkpoint. One learner pod at a time lets each such restart finish (all ranks joined
# and ready again) before the next eviction, instead of a multi-node drain interrupting the
# resume over and over. (0 would block node drains until the run is stopped by hand.)
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: viper-learner
spec:
  maxUnavailable: 1
  unhealthyPodEvictionPolicy: AlwaysAllow
  selector:
    matchLabels: {app: viper-learner}
---
# Headless, for the StatefulSet's stable names (viper-actor-<index>.viper-actor) and scraping.
apiVersion: v1
kind: Service
metadata:
  name: viper-actor
spec:
  clusterIP: None
  selector: {app: viper-actor}
  ports:
    - {name: metrics, port: 9480}
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: viper-actor
spec:
  serviceName: viper-actor
  replicas: 8                     # = actors.count
  podManagementPolicy: Parallel
  selector:
    matchLabels: {app: viper-actor}
  template:
    metadata:
      labels: {app: viper-actor}
      annotations: {prometheus.io/scrape: "true", prometheus.io/port: "9480"}
    spec:
      tolerations:
        - {key: nvidia.com/gpu, operator: Exists, effect: NoSchedule}
      containers:
        - name: actor
          image: viper-rl:latest
          command: ["/bin/sh", "-c"]
          # A restarted pod is a new incarnation: its episodes get fresh identities. /tmp/token:
          # for a run config whose env: section names an EnvService (env.auth_token_file).
          args:
            - printf %s "$VIPER_AUTH_TOKEN" > /tmp/token &&
              exec viper actor --config /etc/viper/run.yaml --index "${HOSTNAME##*-}" --metrics-port 9480
          env:
            - name: VIPER_AUTH_TOKEN
              valueFrom: {secretKeyRef: {name: viper-auth, key: token}}
          ports: [{name: metrics, containerPort: 9480}]
          # An actor serves no gRPC (it is a client of the learner and the captioners); its
          # /metrics is up from its first second, before the policy loads.
          startupProbe:
            httpGet: {path: /metrics, port: metrics}
            periodSeconds: 10
            failureThreshold: 30
          readinessProbe:
            httpGet: {path: /metrics, port: metrics}
            periodSeconds: 10
            timeoutSeconds: 5
            failureThreshold: 3
          livenessProbe:
            httpGet: {path: /metrics, port: metrics}
            periodSeconds: 20
            timeoutSeconds: 10
            failureThreshold: 6
          volumeMounts:
            - {name: config, mountPath: /etc/viper}
            - {name: models, mountPath: /models, readOnly: true}
          resources:
            requests: {cpu: "4", memory: 8Gi, nvidia.com/gpu: 1}
            limits: {nvidia.com/gpu: 1}
      volumes:
        - name: config
          configMap: {name: viper-run}
        - name: models
          persistentVolumeClaim: {claimName: viper-models, readOnly: true}
---
# Each lost actor takes its envs' throughput with it and replays its unacknowledged episodes;
# a quarter at a time keeps the learner fed while nodes drain.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: viper-actor
spec:
  maxUnavailable: 25%
  unhealthyPodEvictionPolicy: AlwaysAllow
  selector:
    matchLabels: {app: viper-actor}
