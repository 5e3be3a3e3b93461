# Ray cluster launcher config for AWS (validated offline in tests; `ray up cluster/aws.yaml`).
# Sizing: one trial = 1 CPU (PPO samples in the trainer process; see cluster/README.md), so a
# c7i.4xlarge worker (16 vCPU) runs 16 trials at once; the paper grid (180 trials x 1000
# iterations) on 10 workers is ~1 day. The head runs the Tune driver and the MLflow server.
cluster_name: cast-rllib
max_workers: 10
upscaling_speed: 1.0
idle_timeout_minutes: 10

provider:
  type: aws
  region: us-east-1
  availability_zone: us-east-1a,us-east-1b
  cache_stopped_nodes: false

auth:
  ssh_user: ubuntu

available_node_types:
  head:
    node_config:
      InstanceType: m7i.xlarge
      ImageId: ami-0c7217cdde317cfec  # Ubuntu 22.04 LTS, us-east-1; change per region
      BlockDeviceMappings:
        - DeviceName: /dev/sda1
          Ebs: {VolumeSize: 100, VolumeType: gp3}
    resources: {CPU: 0}  # no trials on the head: it runs the driver and MLflow
  worker:
    min_workers: 0
    max_workers: 10
    node_config:
      InstanceType: c7i.4xlarge
      ImageId: ami-0c7217cdde317cfec
    resources: {CPU: 16}

head_node_type: head

file_mounts:
  /home/ubuntu/cast-rllib: .   # run `ray up` from the repository root
  # Ray's token: every node and every client must present it (cluster/README.md, "What
  # listens"); make it once on your machine before `ray up`.
  /home/ubuntu/.cast-rllib/ray_token: ~/.cast-rllib/ray_token

setup_commands:
  - sudo apt-get update -y && sudo apt-get install -y python3-venv nfs-common
  - python3 -m venv ~/venv && ~/venv/bin/pip install -q -e ~/cast-rllib
  - echo 'source ~/venv/bin/activate' >> ~/.bashrc
  - chmod 600 ~/.cast-rllib/ray_token
  - >-
    echo 'export RAY_AUTH_MODE=token RAY_AUTH_TOKEN_PATH=$HOME/.cast-rllib/ray_token'
    >> ~/.bashrc

head_start_ray_commands:
  - ~/venv/bin/ray stop
  - >-
    RAY_AUTH_MODE=token RAY_AUTH_TOKEN_PATH=$HOME/.cast-rllib/ray_token
    ~/venv/bin/ray start --head --port=6379 --dashboard-host=127.0.0.1
    --autoscaling-config=~/ray_bootstrap_config.yaml --disable-usage-stats
  # MLflow for the cluster, on the head: sqlite + artifacts under ~/mlflow, on loopback only
  # (port 5000): Tune's MLflow callback runs in the sweep's driver on the head, no worker
  # writes to it; reach it from your machine through an SSH tunnel (cluster/README.md).
  - >-
    nohup ~/venv/bin/mlflow server --host 127.0.0.1 --port 5000
    --backend-store-uri sqlite:////home/ubuntu/mlflow/mlflow.db
    --artifacts-destination /home/ubuntu/mlflow/artifacts > ~/mlflow.log 2>&1 &

worker_start_ray_commands:
  - ~/venv/bin/ray stop
  - >-
    RAY_AUTH_MODE=token RAY_AUTH_TOKEN_PATH=$HOME/.cast-rllib/ray_token
    ~/venv/bin/ray start --address=$RAY_HEAD_IP:6379 --disable-usage-stats
