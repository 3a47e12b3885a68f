# Kubernetes Indexed Job: `completions` shards of one `stablescore batch`, pod k runs
# --shard k/N (JOB_COMPLETION_INDEX), all on one ReadWriteMany volume holding the
# manifest, the meshes (paths in the manifest relative to it) and the outputs.
#
#   kubectl apply -f scripts/batch-k8s.yaml
#
# Keep N (the --shard denominator) equal to `completions`. A retried pod skips the pairs
# its shard already finished (their done.json markers).
apiVersion: batch/v1
kind: Job
metadata:
  name: stablescore-batch
spec:
  completionMode: Indexed
  completions: 8
  parallelism: 8
  backoffLimitPerIndex: 2
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: batch
          image: registry.example.com/stablescore:latest   # an image with the binary on PATH
          command: ["/bin/sh", "-c"]
          args:
            - >-
              exec stablescore batch /data/manifest.json --out /data/out
              --shard "${JOB_COMPLETION_INDEX}/8" --jobs 1 --threads-per-job 4 --quiet
          resources:
            requests: { cpu: "4", memory: 8Gi }
            limits: { memory: 8Gi }
          volumeMounts:
            - { name: data, mountPath: /data }
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: stablescore-data   # ReadWriteMany (NFS, CephFS, EFS, ...)
