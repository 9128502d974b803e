# Optional: the household environments as a service of their own (EnvService, `viper env serve`),
# so that the actors' pods do no environment stepping. Apply it beside viper.yaml and point the
# run config's env: section at it:
#   env:
#     address: viper-env:50072
#     auth_token_file: /tmp/token      # the actor pods write the shared token there
#   kubectl apply -f deploy/k8s/env-service.yaml
# The environments run on CPU: no GPU here. One replica: an actor's session (its envs' state)
# lives in one server process, so replicas behind one name would split sessions; run one
# Deployment + Service per group of actors to scale out. With a single replica a
# PodDisruptionBudget could only block node drains (minAvailable 1) or allow what happens
# anyway, so there is none: an eviction restarts the actors' episodes (fresh incarnations).
# `--backend builtin` is the C++ EnvService; `--backend alfworld` makes the process ALFWorld's
# Python engine (env/alfworld/alfworld_service.py). Both serve grpc.health.v1.Health for the
# probes.
apiVersion: v1
kind: Service
metadata:
  name: viper-env
spec:
  selector: {app: viper-env}
  ports:
    - {name: grpc, port: 50072, targetPort: 50072}
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: viper-env
spec:
  replicas: 1
  selector:
    matchLabels: {app: viper-env}
  template:
    metadata:
      labels: {app: viper-env}
    spec:
      terminationGracePeriodSeconds: 30   # SIGTERM: finishes in-flight calls, exits 0
      containers:
        - name: env
          image: viper-rl:latest
          command: ["/bin/sh", "-c"]
          args:
            - printf %s "$VIPER_AUTH_TOKEN" > /tmp/token &&
              exec viper env serve --backend builtin --address 0.0.0.0 --port 50072
              --max-sessions 64 --auth-token-file /tmp/token
          env:
            - name: VIPER_AUTH_TOKEN
              valueFrom: {secretKeyRef: {name: viper-auth, key: token}}
          ports: [{name: grpc, containerPort: 50072}]
          startupProbe:
            grpc: {port: 50072}
            periodSeconds: 5
            failureThreshold: 60
          readinessProbe:
            grpc: {port: 50072}
            periodSeconds: 10
            timeoutSeconds: 5
            failureThreshold: 3
          livenessProbe:
            grpc: {port: 50072}
            periodSeconds: 20
            timeoutSeconds: 10
            failureThreshold: 6
          resources:
            requests: {cpu: "8", memory: 8Gi}
