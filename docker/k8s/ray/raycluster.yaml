# A Ray cluster for sncm's evaluations and experiments on Kubernetes (KubeRay operator, ray.io/v1).
# Every pod runs the train image (docker/Dockerfile.train: sncm-sim, sncm-train, sncm-export,
# sncm-bench, sncm experiment, the ray extra) and mounts the shared runs volume, where experiment
# stages write their keyed folders. Submit work with rayjob.yaml, or from a pod:
#   sncm-bench nocrash --policy expert --out /srv/runs/nc --ray auto
#   sncm experiment run experiments/default_recipe.toml --ray auto --out /srv/runs/experiments/default
# Not applied to a cluster here (no Kubernetes on these machines): tests/docker checks it statically.
apiVersion: ray.io/v1
kind: RayCluster
metadata:
  name: sncm-ray
  namespace: sncm
  labels:
    app.kubernetes.io/name: sncm-ray
    app.kubernetes.io/part-of: sncm
spec:
  rayVersion: "2.61.0"  # the ray pinned in constraints.txt
  headGroupSpec:
    rayStartParams:
      num-cpus: "0"  # the head schedules; episodes and stages run on the workers
      dashboard-host: "0.0.0.0"
    template:
      spec:
        securityContext:
          runAsNonRoot: true
          runAsUser: 10001
        containers:
          - name: ray-head
            image: sncm-train:0.1.0
            ports:
              - {containerPort: 6379, name: gcs}
              - {containerPort: 8265, name: dashboard}
              - {containerPort: 10001, name: client}
            resources:
              requests: {cpu: "1", memory: 4Gi}
              limits: {cpu: "2", memory: 8Gi}
            volumeMounts:
              - {name: runs, mountPath: /srv/runs}
        volumes:
          - name: runs
            persistentVolumeClaim: {claimName: sncm-runs}
  workerGroupSpecs:
    - groupName: sim
      replicas: 2
      minReplicas: 1
      maxReplicas: 8
      rayStartParams:
        num-cpus: "2"
      template:
        spec:
          securityContext:
            runAsNonRoot: true
            runAsUser: 10001
          containers:
            - name: ray-worker
              image: sncm-train:0.1.0
              env:
                - {name: OMP_NUM_THREADS, value: "1"}  # one simulator episode a CPU
              resources:
                requests: {cpu: "2", memory: 6Gi}
                limits: {cpu: "2", memory: 8Gi}
              volumeMounts:
                - {name: runs, mountPath: /srv/runs}
          volumes:
            - name: runs
              persistentVolumeClaim: {claimName: sncm-runs}
