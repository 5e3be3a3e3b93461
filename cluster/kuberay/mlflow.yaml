# MLflow tracking server for the KubeRay cluster: sqlite + artifacts on a PVC, a ClusterIP
# Service `mlflow:5000` (reach it with `kubectl port-forward svc/mlflow 5000`). It binds the
# pod's interfaces (0.0.0.0) so that the Service reaches it, and has no authentication: keep
# the Service ClusterIP (never LoadBalancer/NodePort) and the namespace's NetworkPolicy tight.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: mlflow
spec:
  replicas: 1
  selector:
    matchLabels: {app: mlflow}
  template:
    metadata:
      labels: {app: mlflow}
    spec:
      containers:
        - name: mlflow
          image: ghcr.io/example/cast-rllib:latest
          command: ["mlflow", "server", "--host", "0.0.0.0", "--port", "5000",
                    "--backend-store-uri", "sqlite:////mlflow/mlflow.db",
                    "--artifacts-destination", "/mlflow/artifacts"]
          ports:
            - {containerPort: 5000}
          resources:
            requests: {cpu: "1", memory: 2Gi}
          volumeMounts:
            - {name: mlflow, mountPath: /mlflow}
      volumes:
        - name: mlflow
          persistentVolumeClaim: {claimName: mlflow}
---
apiVersion: v1
kind: Service
metadata:
  name: mlflow
spec:
  selector: {app: mlflow}
  ports:
    - {port: 5000, targetPort: 5000}
