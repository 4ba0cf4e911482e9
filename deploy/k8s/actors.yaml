# Actors: stateless, scale with `kubectl scale deployment/actor --replicas=N`. Each pod drives
# GENEPI_ACTOR_AGENTS agents (5: the two replicas drive the run's 10, as in Compose) and names itself
# after its pod name ({hostname}), which also seeds its roads and exploration noise.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: actor
  labels: {app.kubernetes.io/name: genepi, app.kubernetes.io/component: actor}
spec:
  replicas: 2
  selector:
    matchLabels: {app.kubernetes.io/name: genepi, app.kubernetes.io/component: actor}
  template:
    metadata:
      labels: {app.kubernetes.io/name: genepi, app.kubernetes.io/component: actor}
      annotations: {prometheus.io/scrape: "true", prometheus.io/port: "9464"}
    spec:
      securityContext: {runAsNonRoot: true, runAsUser: 10001}
      terminationGracePeriodSeconds: 30
      containers:
        - name: actor
          image: genepi
          args: ["actor"]
          env:
            - {name: GENEPI_ACTOR_AGENTS, value: "5"}
            - {name: GENEPI_LEARNER, value: "http://learner:50052"}
            - {name: GENEPI_REPLAY, value: "http://replay-0.replay:50051,http://replay-1.replay:50051"}
            - {name: GENEPI_ACTOR_ID, value: "actor-{hostname}"}
            - {name: GENEPI_METRICS_LISTEN, value: "0.0.0.0:9464"}
            - {name: GENEPI_LOG_FORMAT, value: json}
            - name: GENEPI_TOKEN
              valueFrom: {secretKeyRef: {name: genepi-token, key: token}}
          ports:
            - {name: metrics, containerPort: 9464}
          # No gRPC server here: liveness through its metrics endpoint.
          livenessProbe:
            httpGet: {path: /metrics, port: 9464}
            initialDelaySeconds: 10
            periodSeconds: 10
          resources:
            requests: {cpu: 500m, memory: 512Mi}
