# The evaluator: noise-free rounds every few seconds with the latest parameters, reported to the learner.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: evaluator
  labels: {app.kubernetes.io/name: genepi, app.kubernetes.io/component: evaluator}
spec:
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: genepi, app.kubernetes.io/component: evaluator}
  template:
    metadata:
      labels: {app.kubernetes.io/name: genepi, app.kubernetes.io/component: evaluator}
      annotations: {prometheus.io/scrape: "true", prometheus.io/port: "9464"}
    spec:
      securityContext: {runAsNonRoot: true, runAsUser: 10001}
      containers:
        - name: evaluator
          image: genepi
          args: ["evaluator", "--eval-every-s", "5"]
          env:
            - {name: GENEPI_LEARNER, value: "http://learner:50052"}
            - {name: GENEPI_AGENTS, value: "10"}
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
