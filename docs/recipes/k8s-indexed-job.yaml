# A Kubernetes Indexed Job running an excavlog campaign in 3 shards, one pod each.
# The Job controller gives each pod JOB_COMPLETION_INDEX (0, 1, 2); JOB_COMPLETIONS must
# equal spec.completions. Merge afterwards: excavlog merge /data/out/shard-* --out /data/out/all
apiVersion: batch/v1
kind: Job
metadata:
  name: excavlog-campaign
spec:
  completionMode: Indexed
  completions: 3
  parallelism: 3
  backoffLimit: 3
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: campaign
          image: excavlog:latest
          command:
            - /bin/sh
            - -c
            - >-
              excavlog replay campaign /data/logs
              --controller-file /data/variants.toml
              --shard auto --quiet
              --out /data/out/shard-$JOB_COMPLETION_INDEX
          env:
            - name: JOB_COMPLETIONS
              value: "3"
          volumeMounts:
            - name: data
              mountPath: /data
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: excavlog-data
