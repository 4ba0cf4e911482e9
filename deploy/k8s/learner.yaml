# The learner: one replica (Recreate, never two at once) with its checkpoints and run folder on a
# persistent volume; a restarted pod resumes from the last checkpoint. Its Service exposes the Learner
# and Policy services (port 50052) to actors, the evaluator and policy clients.
apiVersion: v1
kind: Service
metadata:
  name: learner
  labels: {app.kubernetes.io/name: genepi, app.kubernetes.io/component: learner}
spec:
  selector: {app.kubernetes.io/name: genepi, app.kubernetes.io/component: learner}
  ports:
    - {name: grpc, port: 50052}
    - {name: metrics, port: 9464}
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: learner-data
  labels: {app.kubernetes.io/name: genepi, app.kubernetes.io/component: learner}
spec:
  accessModes: [ReadWriteOnce]
  resources:
    requests: {storage: 1Gi}
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: learner
  labels: {app.kubernetes.io/name: genepi, app.kubernetes.io/component: learner}
spec:
  replicas: 1
  strategy: {type: Recreate}
  selector:
    matchLabels: {app.kubernetes.io/name: genepi, app.kubernetes.io/component: learner}
  template:
    metadata:
      labels: {app.kubernetes.io/name: genepi, app.kubernetes.io/component: learner}
      annotations: {prometheus.io/scrape: "true", prometheus.io/port: "9464"}
    spec:
      securityContext: {runAsNonRoot: true, runAsUser: 10001, fsGroup: 10001}
      terminationGracePeriodSeconds: 60
      containers:
        - name: learner
          image: genepi
          args:
            - learner
            - --agents=10
            - --no-stop
            - --max-minutes=600
            - --resume=/data/checkpoints
            - --out=/data/run
            - --quiet
          env:
            - {name: GENEPI_LEARNER_LISTEN, value: "0.0.0.0:50052"}
            - {name: GENEPI_REPLAY, value: "http://replay-0.replay:50051,http://replay-1.replay:50051"}
            - {name: GENEPI_METRICS_LISTEN, value: "0.0.0.0:9464"}
            - {name: GENEPI_LOG_FORMAT, value: json}
            - name: GENEPI_TOKEN
              valueFrom: {secretKeyRef: {name: genepi-token, key: token}}
          ports:
            - {name: grpc, containerPort: 50052}
            - {name: metrics, containerPort: 9464}
          readinessProbe:
            grpc: {port: 50052}
            periodSeconds: 5
          livenessProbe:
            grpc: {port: 50052}
            initialDelaySeconds: 10
            periodSeconds: 10
          resources:
            requests: {cpu: "1", memory: 2Gi}
          volumeMounts:
            - {name: data, mountPath: /data}
      volumes:
        - name: data
          persistentVolumeClaim: {claimName: learner-data}
