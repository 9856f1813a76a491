# patchpose inference service. Stateless: every replica loads the same baked-in models, so replicas
# scale out behind the Service (see hpa.yaml). One uvicorn process per pod; onnxruntime's intra-op
# threads match the CPU limit.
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
            - name: PATCHPOSE_LOG_LEVEL
              value: info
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
        # multipart uploads larger than 1 MiB spool to /tmp
        - name: tmp
          emptyDir:
            sizeLimit: 256Mi
