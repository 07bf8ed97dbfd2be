# One sncm-serve process per pod (the drift monitor and micro-batcher are per-process state);
# scale with replicas (hpa.yaml). Each pod's monitor sees its share of the traffic: docker/README.md.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: sncm
  labels:
    app.kubernetes.io/name: sncm
    app.kubernetes.io/component: serve
spec:
  replicas: 2
  revisionHistoryLimit: 5
  selector:
    matchLabels:
      app.kubernetes.io/name: sncm
      app.kubernetes.io/component: serve
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 0     # a new bundle or image rolls out without losing capacity
      maxSurge: 1
  template:
    metadata:
      labels:
        app.kubernetes.io/name: sncm
        app.kubernetes.io/component: serve
      annotations:
        # For a Prometheus that discovers pods by annotation (no Prometheus Operator).
        prometheus.io/scrape: "true"
        prometheus.io/port: "8000"
        prometheus.io/path: /metrics
    spec:
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: sncm
          image: sncm-serve
          imagePullPolicy: IfNotPresent
          ports:
            - name: http
              containerPort: 8000
              protocol: TCP
            - name: grpc
              containerPort: 8001
              protocol: TCP
          env:
            - name: SNCM_HOST
              value: "0.0.0.0"
            - name: SNCM_PORT
              value: "8000"
            - name: SNCM_GRPC_PORT
              value: "8001"
            # A directory on the bundles volume; change it (kubectl set env) to roll out a new bundle.
            - name: SNCM_BUNDLE
              value: /models/v1
            # onnxruntime threads = the CPUs this pod may use (limits.cpu, rounded up to whole cores).
            - name: SNCM_THREADS
              valueFrom:
                resourceFieldRef:
                  containerName: sncm
                  resource: limits.cpu
                  divisor: "1"
            - name: SNCM_INTER_OP_THREADS
              value: "1"
            - name: SNCM_MAX_BATCH_SIZE
              value: "32"
            - name: SNCM_MAX_WAIT_MS
              value: "0"
            - name: SNCM_ADMIN_TOKEN
              valueFrom:
                secretKeyRef:
                  name: sncm-admin
                  key: token
                  optional: true    # no secret: /admin/reload stays disabled (403)
            - name: OMP_NUM_THREADS
              value: "1"
          resources:
            # requests = limits: Guaranteed QoS, no CPU throttling surprises in the latency tail.
            requests:
              cpu: "2"
              memory: 1Gi
            limits:
              cpu: "2"
              memory: 1Gi
          startupProbe:
            httpGet:
              path: /v2/health/live
              port: http
            periodSeconds: 2
            failureThreshold: 30
          livenessProbe:
            httpGet:
              path: /v2/health/live
              port: http
            periodSeconds: 10
            timeoutSeconds: 2
            failureThreshold: 3
          readinessProbe:
            # Ready only once a verified bundle is loaded; a pod with none gets no traffic.
            httpGet:
              path: /v2/health/ready
              port: http
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 2
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: [ALL]
          volumeMounts:
            - name: bundles
              mountPath: /models
              readOnly: true
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: bundles
          persistentVolumeClaim:
            claimName: sncm-bundles
            readOnly: true
        - name: tmp
          emptyDir:
            sizeLimit: 64Mi
