# A sweep split over 16 pods as a Kubernetes Indexed Job. Build an image with
# the eha-sweep binary on the PATH and this repository at /opt/eha-sweep,
# and give the pods a shared volume at /work; then
#   kubectl apply -f scripts/k8s-indexed-job.yaml
#   kubectl wait --for=condition=complete job/eha-sweep --timeout=2h
#   eha-sweep merge /work/results/certification-hot-day.shard-*-of-16 --out /work/results/certification-hot-day
apiVersion: batch/v1
kind: Job
metadata:
  name: eha-sweep
spec:
  completionMode: Indexed
  completions: 16
  parallelism: 16
  backoffLimit: 32
  template:
    spec:
      restartPolicy: OnFailure
      containers:
        - name: shard
          image: eha-sweep:latest
          workingDir: /opt/eha-sweep
          env:
            - name: SHARDS
              value: "16"
          command: ["sh", "scripts/k8s-shard.sh"]
          args: ["sweeps/certification-hot-day.toml", "/work/results/certification-hot-day"]
          resources:
            requests:
              cpu: "8"
              memory: 2Gi
          volumeMounts:
            - name: work
              mountPath: /work
      volumes:
        - name: work
          persistentVolumeClaim:
            claimName: eha-sweep-work
