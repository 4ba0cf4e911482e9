# The learner: a Job, as in Compose (`restart: on-failure`): it runs until `genepi train`'s stop rule
# (qualified, or 10 minutes) and is then complete; a pod that crashes or is evicted is replaced and
# continues from the last checkpoint on the persistent volume (--auto-resume: a fresh start while
# there is none). Its Service exposes the Learner and Policy services (port 50052) to actors, the
# evaluator and policy clients.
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
apiVersion: batch/v1
kind: Job
metadata:
  name: learner
  labels: {app.kubernetes.io/name: genepi, app.kubernetes.io/component: learner}
spec:
  # One pod at a time; a failed one is retried (on the same volume) up to 10 times.
  parallelism: 1
  completions: 1
  backoffLimit: 10
  template:
    metadata:
      labels: {app.kubernetes.io/name: genepi, app.kubernetes.io/component: learner}
      annotations: {prometheus.io/scrape: "true", prometheus.io/port: "9464"}
    spec:
      restartPolicy: OnFailure
      securityContext: {runAsNonRoot: true, runAsUser: 10001, fsGroup: 10001}
      terminationGracePeriodSeconds: 60
      containers:
        - name: learner
          image: genepi
          args:
            - learner
            - --agents=10
            - --stop-on-qualification
            - --checkpoint-dir=/data/checkpoints
            - --auto-resume
            - --checkpoint-every-s=30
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
            requests: {cpu: "2", memory: 2Gi}   # the step runs its critic and actor halves on two threads
          volumeMounts:
            - {name: data, mountPath: /data}
      volumes:
        - name: data
          persistentVolumeClaim: {claimName: learner-data}
