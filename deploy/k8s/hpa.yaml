# Scale on CPU: inference is CPU-bound (onnxruntime), and replicas are interchangeable.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: patchpose
  labels:
    app.kubernetes.io/name: patchpose
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: patchpose
  minReplicas: 2
  maxReplicas: 10
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
  behavior:
    scaleUp:
      stabilizationWindowSeconds: 0
      policies:
        - type: Pods
          value: 2
          periodSeconds: 30
    scaleDown:
      stabilizationWindowSeconds: 300
      policies:
        - type: Pods
          value: 1
          periodSeconds: 60
