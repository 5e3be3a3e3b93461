# KubeRay RayCluster for cast-rllib sweeps (validated offline in tests).
# Image: build from the repository (`pip install .` on rayproject/ray:2.61.0-py311-cpu).
# Trials are 1 CPU each: a worker pod with 8 CPUs runs 8 trials. MLflow runs as its own
# Deployment/Service (`mlflow` below, sqlite on a PVC), reached at http://mlflow:5000.
apiVersion: ray.io/v1
kind: RayCluster
metadata:
  name: cast-rllib
  labels: {app: cast-rllib}
spec:
  rayVersion: "2.61.0"
  headGroupSpec:
    rayStartParams:
      dashboard-host: "0.0.0.0"
      num-cpus: "0"          # the head runs the Tune driver only
    template:
      spec:
        containers:
          - name: ray-head
            image: ghcr.io/example/cast-rllib:latest
            env:
              - {name: MLFLOW_TRACKING_URI, value: "http://mlflow:5000"}
            ports:
              - {containerPort: 6379, name: gcs}
              - {containerPort: 8265, name: dashboard}
            resources:
              requests: {cpu: "2", memory: 8Gi}
              limits: {cpu: "2", memory: 8Gi}
            volumeMounts:
              - {name: cast-runs, mountPath: /cast_runs}
        volumes:
          - name: cast-runs
            persistentVolumeClaim: {claimName: cast-runs}   # ReadWriteMany: Tune storage
  workerGroupSpecs:
    - groupName: trials
      replicas: 2
      minReplicas: 0
      maxReplicas: 20
      rayStartParams:
        num-cpus: "8"
      template:
        spec:
          containers:
            - name: ray-worker
              image: ghcr.io/example/cast-rllib:latest
              env:
                - {name: MLFLOW_TRACKING_URI, value: "http://mlflow:5000"}
              resources:
                requests: {cpu: "8", memory: 16Gi}
                limits: {cpu: "8", memory: 16Gi}
              volumeMounts:
                - {name: cast-runs, mountPath: /cast_runs}
          volumes:
            - name: cast-runs
              persistentVolumeClaim: {claimName: cast-runs}
