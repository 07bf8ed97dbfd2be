apiVersion: v1
kind: Service
metadata:
  name: sncm
  labels:
    app.kubernetes.io/name: sncm
    app.kubernetes.io/component: serve
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: sncm
    app.kubernetes.io/component: serve
  ports:
    - name: http
      port: 80
      targetPort: http
      protocol: TCP
    - name: grpc
      port: 8001
      targetPort: grpc
      protocol: TCP
      appProtocol: grpc
