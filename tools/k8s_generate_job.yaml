# Generate a viewmap dataset with a Kubernetes Indexed Job: one pod per
# shard. viewmap reads JOB_COMPLETION_INDEX (set by Kubernetes) as the shard
# index and VIEWMAP_SHARD_COUNT as the shard count, which must equal
# `completions`. All pods write to one shared volume; the pod that finds
# the dataset complete writes manifest.json. Failed pods are retried and
# resume where they stopped.
#
#   kubectl apply -f tools/k8s_generate_job.yaml
#
# Adjust the image (any image with the viewmap binary and the config), the
# volume, and completions/parallelism together with VIEWMAP_SHARD_COUNT.
apiVersion: batch/v1
kind: Job
metadata:
  name: viewmap-generate
spec:
  completionMode: Indexed
  completions: 32
  parallelism: 32
  backoffLimitPerIndex: 3
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: generate
          image: registry.example.com/viewmap:latest
          command: ["viewmap", "generate", "--config", "/config/dataset.toml", "--out", "/data/viewmap", "--quiet"]
          env:
            - name: VIEWMAP_SHARD_COUNT
              value: "32"
          resources:
            requests: { cpu: "4", memory: 2Gi }
            limits: { memory: 4Gi }
          volumeMounts:
            - { name: data, mountPath: /data }
            - { name: config, mountPath: /config }
      volumes:
        - name: data
          persistentVolumeClaim: { claimName: viewmap-data }   # ReadWriteMany
        - name: config
          configMap: { name: viewmap-config }                  # holds dataset.toml
