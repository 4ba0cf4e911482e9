# Replay shards: a StatefulSet gives them stable names (replay-0, replay-1) behind a headless Service,
# so the learner and the actors address each shard as replay-N.replay:50051; each shard keeps its
# checkpoint on its own volume.
apiVersion: v1
kind: Service
metadata:
  name: replay
  labels: {app.kubernetes.io/name: genepi, app.kubernetes.io/component: replay}
spec:
  clusterIP: None
  selector: {app.kubernetes.io/name: genepi, app.kubernetes.io/component: replay}
  ports:
    - {name: grpc, port: 50051}
    - {name: metrics, port: 9464}
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: replay
  labels: {app.kubernetes.io/name: genepi, app.kubernetes.io/component: replay}
spec:
  serviceName: replay
  replicas: 2
  podManagementPolicy: Parallel
  selector:
    matchLabels: {app.kubernetes.io/name: genepi, app.kubernetes.io/component: replay}
  template:
    metadata:
      labels: {app.kubernetes.io/name: genepi, app.kubernetes.io/component: replay}
      annotations: {prometheus.io/scrape: "true", prometheus.io/port: "9464"}
    spec:
      securityContext: {runAsNonRoot: true, runAsUser: 10001, fsGroup: 10001}
      terminationGracePeriodSeconds: 60
      containers:
        - name: replay
          image: genepi
          # One of 2 shards (raise both with `replicas`): the run's table split as in Compose.
          args: ["replay", "--id", "{hostname}", "--shards", "2", "--checkpoint-dir", "/data/checkpoint", "--checkpoint-interval-s", "30"]
          env:
            - {name: GENEPI_REPLAY_LISTEN, value: "0.0.0.0:50051"}
            - {name: GENEPI_METRICS_LISTEN, value: "0.0.0.0:9464"}
            - {name: GENEPI_LOG_FORMAT, value: json}
            - name: GENEPI_TOKEN
              valueFrom: {secretKeyRef: {name: genepi-token, key: token}}
          ports:
            - {name: grpc, containerPort: 50051}
            - {name: metrics, containerPort: 9464}
          readinessProbe:
            grpc: {port: 50051}
            periodSeconds: 5
          livenessProbe:
            grpc: {port: 50051}
            initialDelaySeconds: 10
            periodSeconds: 10
          resources:
            requests: {cpu: 500m, memory: 1Gi}
          volumeMounts:
            - {name: data, mountPath: /data}
  volumeClaimTemplates:
    - metadata:
        name: data
      spec:
        accessModes: [ReadWriteOnce]
        resources:
          requests: {storage: 2Gi}
