apiVersion: v1
kind: Service
metadata:
  name: patchpose
  labels:
    app.kubernetes.io/name: patchpose
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: patchpose
  ports:
    - name: http
      port: 80
      targetPort: http
      protocol: TCP
