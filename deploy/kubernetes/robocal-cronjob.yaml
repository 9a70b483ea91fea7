# robocal nightly on Kubernetes: a CronJob launching an Indexed Job of 8 pods, one shard
# each. robocal reads JOB_COMPLETION_INDEX (set by Kubernetes) and ROBOCAL_SHARDS (the
# Job's completions, set below: keep the two equal). Archive and output are on shared
# volumes; the archive is mounted read-only.
apiVersion: batch/v1
kind: CronJob
metadata:
  name: robocal-nightly
spec:
  schedule: "30 3 * * *"
  timeZone: "Etc/UTC"
  concurrencyPolicy: Forbid
  successfulJobsHistoryLimit: 7
  failedJobsHistoryLimit: 7
  jobTemplate:
    spec:
      completionMode: Indexed
      completions: 8
      parallelism: 8
      backoffLimitPerIndex: 2
      template:
        spec:
          restartPolicy: Never
          containers:
            - name: robocal
              image: registry.example.invalid/robocal:0.1.0
              # Exit 1 (some sessions failed, see the failures table) is not a pod failure.
              command: ["/bin/sh", "-c", "robocal run /etc/robocal/nightly.yaml --wait || [ $? -eq 1 ]"]
              env:
                - name: ROBOCAL_SHARDS
                  value: "8"
                - name: ROBOCAL_ARCHIVE
                  value: /data/sessions
                - name: ROBOCAL_OUT
                  value: /data/robocal
              resources:
                requests: {cpu: "2", memory: 4Gi}
                limits: {memory: 8Gi}
              volumeMounts:
                - {name: sessions, mountPath: /data/sessions, readOnly: true}
                - {name: tables, mountPath: /data/robocal}
                - {name: config, mountPath: /etc/robocal, readOnly: true}
          volumes:
            - name: sessions
              persistentVolumeClaim: {claimName: robocal-sessions, readOnly: true}
            - name: tables
              persistentVolumeClaim: {claimName: robocal-tables}
            - name: config
              configMap: {name: robocal-config}
