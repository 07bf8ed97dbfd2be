# The runs volume the Ray pods share: experiment stages' keyed folders, evaluation records, datasets
# and checkpoints (ReadWriteMany: every worker writes its stage's folder). Needs a file-storage class.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: sncm-runs
  namespace: sncm
  labels:
    app.kubernetes.io/part-of: sncm
spec:
  accessModes: [ReadWriteMany]
  resources:
    requests:
      storage: 200Gi
