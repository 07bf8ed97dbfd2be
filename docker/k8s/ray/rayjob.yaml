# Runs an experiment file on a Ray cluster of its own (KubeRay operator, ray.io/v1): the entrypoint
# is `sncm experiment run` with --ray auto, so each stage is a Ray task on the workers, keyed by its
# inputs under the shared runs volume; resubmitting the job resumes (done stages are skipped).
# Not applied to a cluster here: tests/docker checks it statically.
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: sncm-default-recipe
  namespace: sncm
  labels:
    app.kubernetes.io/name: sncm-default-recipe
    app.kubernetes.io/part-of: sncm
spec:
  entrypoint: >-
    sncm experiment run /src/experiments/default_recipe.toml --ray auto
    --out /srv/runs/experiments/default_recipe
  shutdownAfterJobFinishes: true
  ttlSecondsAfterFinished: 600
  submissionMode: K8sJobMode
  rayClusterSpec:
    rayVersion: "2.61.0"
    headGroupSpec:
      rayStartParams:
        num-cpus: "0"
      template:
        spec:
          securityContext:
            runAsNonRoot: true
            runAsUser: 10001
          containers:
            - name: ray-head
              image: sncm-train:0.1.0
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
                  - {name: OMP_NUM_THREADS, value: "1"}
                resources:
                  requests: {cpu: "2", memory: 6Gi}
                  limits: {cpu: "2", memory: 8Gi}
                volumeMounts:
                  - {name: runs, mountPath: /srv/runs}
            volumes:
              - name: runs
                persistentVolumeClaim: {claimName: sncm-runs}
