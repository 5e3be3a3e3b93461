# KubeRay RayJob: one sweep on a cluster created for it and torn down afterwards (validated
# offline in tests). `kubectl apply -f cluster/kuberay/rayjob.yaml`; follow with
# `kubectl logs -f job/cast-paper-sweep`. Results: the MLflow server (http://mlflow:5000).
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: cast-paper-sweep
spec:
  entrypoint: >-
    cast-rllib sweep tune_configs/paper.yaml --address auto
    --mlflow-uri http://mlflow:5000 --storage /cast_runs
  shutdownAfterJobFinishes: true
  ttlSecondsAfterFinished: 600
  runtimeEnvYAML: |
    working_dir: /app
  rayClusterSpec:
    rayVersion: "2.61.0"
    headGroupSpec:
      rayStartParams:
        dashboard-host: "0.0.0.0"
        num-cpus: "0"
      template:
        spec:
          containers:
            - name: ray-head
              image: ghcr.io/example/cast-rllib:latest
              resources:
                requests: {cpu: "2", memory: 8Gi}
                limits: {cpu: "2", memory: 8Gi}
              volumeMounts:
                - {name: cast-runs, mountPath: /cast_runs}
          volumes:
            - name: cast-runs
              persistentVolumeClaim: {claimName: cast-runs}
    workerGroupSpecs:
      - groupName: trials
        replicas: 4
        minReplicas: 0
        maxReplicas: 20
        rayStartParams:
          num-cpus: "8"
        template:
          spec:
            containers:
              - name: ray-worker
                image: ghcr.io/example/cast-rllib:latest
                resources:
                  requests: {cpu: "8", memory: 16Gi}
                  limits: {cpu: "8", memory: 16Gi}
                volumeMounts:
                  - {name: cast-runs, mountPath: /cast_runs}
            volumes:
              - name: cast-runs
                persistentVolumeClaim: {claimName: cast-runs}
