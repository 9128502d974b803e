# VIPER-RL on Kubernetes: the captioning service, R learner ranks (StatefulSet, rank = ordinal)
# and N actors (StatefulSet, index = ordinal), all from the image of deploy/Dockerfile.
#   kubectl create secret generic viper-auth --from-literal=token="$(openssl rand -hex 32)"
#   kubectl create configmap viper-run --from-file=run.yaml=configs/cluster-k8s.yaml
#   kubectl apply -f deploy/k8s/viper.yaml
# Volumes: `viper-models` (read-only: the policy base/adapter and the captioner folders, e.g. a real
# Mistral-7B + Florence-2 or the embedded tiny ones) and `viper-runs` (the learner's WAL,
# checkpoints, ledger and metrics CSV; rank 0 writes it, a restarted pod resumes from it).
# Keep the StatefulSets' replicas equal to learner.ranks and actors.count of the run config.
apiVersion: v1
kind: Service
metadata:
  name: viper-captioner
spec:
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
  replicas: 1
  selector:
    matchLabels: {app: viper-captioner}
  template:
    metadata:
      labels: {app: viper-captioner}
      annotations: {prometheus.io/scrape: "true", prometheus.io/port: "9461"}
    spec:
      containers:
        - name: captioner
          image: viper-rl:latest
          command: ["/bin/sh", "-c"]
          args:
            - printf %s "$VIPER_AUTH_TOKEN" > /tmp/token &&
              exec viper captioner serve --model /models/captioner --address 0.0.0.0 --port 50071
              --metrics-address 0.0.0.0:9461 --max-batch 16 --max-wait-ms 5 --auth-token-file /tmp/token
          env:
            - name: VIPER_AUTH_TOKEN
              valueFrom: {secretKeyRef: {name: viper-auth, key: token}}
          ports: [{containerPort: 50071}, {containerPort: 9461}]
          volumeMounts: [{name: models, mountPath: /models, readOnly: true}]
          resources:
            requests: {cpu: "4", memory: 8Gi}
            # limits: {nvidia.com/gpu: 1}   # with a CUDA build
      volumes:
        - name: models
          persistentVolumeClaim: {claimName: viper-models, readOnly: true}
---
# Headless: stable names viper-learner-<rank>.viper-learner for the actors and the c10d store.
apiVersion: v1
kind: Service
metadata:
  name: viper-learner
spec:
  clusterIP: None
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
  replicas: 2                     # = learner.ranks
  podManagementPolicy: Parallel   # ranks rendezvous through rank 0's store
  selector:
    matchLabels: {app: viper-learner}
  template:
    metadata:
      labels: {app: viper-learner}
      annotations: {prometheus.io/scrape: "true", prometheus.io/port: "9470"}
    spec:
      terminationGracePeriodSeconds: 180   # SIGTERM writes a checkpoint before exiting
      containers:
        - name: learner
          image: viper-rl:latest
          command: ["/bin/sh", "-c"]
          args: ['exec viper learner ppo --config /etc/viper/run.yaml --rank "${HOSTNAME##*-}"']
          env:
            - name: VIPER_AUTH_TOKEN
              valueFrom: {secretKeyRef: {name: viper-auth, key: token}}
          ports: [{containerPort: 50070}, {containerPort: 50071}, {containerPort: 9470}]
          volumeMounts:
            - {name: config, mountPath: /etc/viper}
            - {name: models, mountPath: /models, readOnly: true}
            - {name: runs, mountPath: /var/lib/viper/runs}
          resources:
            requests: {cpu: "8", memory: 32Gi}
            # limits: {nvidia.com/gpu: 1}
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
      containers:
        - name: actor
          image: viper-rl:latest
          command: ["/bin/sh", "-c"]
          # A restarted pod is a new incarnation: its episodes get fresh identities.
          args: ['exec viper actor --config /etc/viper/run.yaml --index "${HOSTNAME##*-}" --metrics-port 9480']
          env:
            - name: VIPER_AUTH_TOKEN
              valueFrom: {secretKeyRef: {name: viper-auth, key: token}}
          ports: [{containerPort: 9480}]
          volumeMounts:
            - {name: config, mountPath: /etc/viper}
            - {name: models, mountPath: /models, readOnly: true}
          resources:
            requests: {cpu: "4", memory: 8Gi}
      volumes:
        - name: config
          configMap: {name: viper-run}
        - name: models
          persistentVolumeClaim: {claimName: viper-models, readOnly: true}
