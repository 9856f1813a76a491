# patchpose inference service. Stateless: every replica loads the same baked-in models, so replicas
# scale out behind the Service (see hpa.yaml). One uvicorn process per pod; onnxruntime's intra-op
# threads match the CPU limit. Each pod admits a bounded amount of work and refuses the rest with
# 503 + Retry-After at once (docs/reliability.md), so the HPA sees the CPU while clients see fast refusals.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: patchpose
  labels:
    app.kubernetes.io/name: patchpose
spec:
  replicas: 2
  revisionHistoryLimit: 3
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxSurge: 1
      maxUnavailable: 0
  selector:
    matchLabels:
      app.kubernetes.io/name: patchpose
  template:
    metadata:
      labels:
        app.kubernetes.io/name: patchpose
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8000"
        prometheus.io/path: /metrics
    spec:
      # preStop (5 s) + PATCHPOSE_DRAIN_TIMEOUT_S (20 s) fit in the grace period, with 5 s to spare
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: patchpose
          image: patchpose:0.1.0
          imagePullPolicy: IfNotPresent
          ports:
            - name: http
              containerPort: 8000
              protocol: TCP
          env:
            - name: PATCHPOSE_HOST
              value: "0.0.0.0"
            - name: PATCHPOSE_PORT
              value: "8000"
            - name: PATCHPOSE_MODELS_DIR
              value: /app/models
            - name: PATCHPOSE_INTRA_OP_THREADS
              value: "2"
            - name: PATCHPOSE_MAX_BATCH_SIZE
              value: "256"
            - name: PATCHPOSE_MAX_DELAY_MS
              value: "2"
            - name: PATCHPOSE_MAX_QUEUE_PATCHES
              value: "8192"
            - name: PATCHPOSE_MAX_IMAGE_BYTES
              value: "20971520"
            - name: PATCHPOSE_MAX_BUFFERED_BODY_BYTES
              value: "134217728"
            # admission control (service/admission.py): work computing at once, the queue, the deadline
            - name: PATCHPOSE_REQUEST_TIMEOUT_S
              value: "30"
            - name: PATCHPOSE_MAX_INFLIGHT_REQUESTS
              value: "8"
            - name: PATCHPOSE_MAX_INFLIGHT_COST
              value: "10000"
            - name: PATCHPOSE_MAX_REQUEST_COST
              value: "40000"
            - name: PATCHPOSE_MAX_QUEUED_REQUESTS
              value: "32"
            - name: PATCHPOSE_MAX_QUEUE_WAIT_S
              value: "5"
            # readiness: every model must load (a broken image stalls the rollout instead of serving less)
            - name: PATCHPOSE_READY_REQUIRES_ALL_MODELS
              value: "true"
            - name: PATCHPOSE_DRAIN_TIMEOUT_S
              value: "20"
            - name: PATCHPOSE_MALLOC_ARENA_MAX
              value: "2"
            # API keys (comma-separated bearer tokens) from a Secret; without it every endpoint is open
            - name: PATCHPOSE_API_KEYS
              valueFrom:
                secretKeyRef:
                  name: patchpose-api-keys
                  key: keys
                  optional: true
            - name: PATCHPOSE_LOG_LEVEL
              value: info
          # memory: the peak under twice the capacity and a 100-request burst stays under 1 GiB (docs/reliability.md);
          # the limit leaves room for the worst case the settings allow (8 large images in flight, full body budget)
          resources:
            requests:
              cpu: "1"
              memory: 1Gi
            limits:
              cpu: "2"
              memory: 2Gi
          # Models load in the background after start-up: allow up to 5 minutes before liveness applies.
          startupProbe:
            httpGet:
              path: /health/ready
              port: http
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 60
          livenessProbe:
            httpGet:
              path: /health/live
              port: http
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          readinessProbe:
            httpGet:
              path: /health/ready
              port: http
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 2
          lifecycle:
            preStop:
              # keep serving while the endpoint is removed from the Service, then SIGTERM drains uvicorn
              exec:
                command: ["sleep", "5"]
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: tmp
              mountPath: /tmp
      volumes:
        # request bodies are held in memory (bounded), never spooled; /tmp is only for the libraries' own use
        - name: tmp
          emptyDir:
            sizeLimit: 16Mi
