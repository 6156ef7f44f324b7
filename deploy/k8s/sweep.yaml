# An experiment sweep as an Indexed Job: completion index i runs world seed i of a preset in one
# process (`paprl experiment`, in-process mode) and writes its CSVs, summary and plots to the
# results volume under seed-i/. Five completions = the reported seeds 0-4.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: paprl-results
spec:
  accessModes: ["ReadWriteMany"]
  resources:
    requests: {storage: 2Gi}
---
apiVersion: batch/v1
kind: Job
metadata:
  name: paprl-sweep-fig3-single-rotating
  labels: {app.kubernetes.io/name: paprl, app.kubernetes.io/component: sweep}
spec:
  completionMode: Indexed
  completions: 5
  parallelism: 5
  backoffLimit: 2
  template:
    metadata:
      labels: {app.kubernetes.io/name: paprl, app.kubernetes.io/component: sweep}
    spec:
      restartPolicy: Never
      securityContext: {runAsNonRoot: true, runAsUser: 10001, runAsGroup: 10001, fsGroup: 10001}
      containers:
        - name: experiment
          image: paprl:local
          imagePullPolicy: IfNotPresent
          workingDir: /data/results
          command: ["paprl"]
          # JOB_COMPLETION_INDEX is set by the Job controller; $(…) is expanded by Kubernetes.
          args:
            - experiment
            - fig3-single-rotating
            - --first-seed
            - $(JOB_COMPLETION_INDEX)
            - --seeds
            - "1"
            - --jobs
            - "1"
            - --out
            - /data/results/seed-$(JOB_COMPLETION_INDEX)
          env:
            - {name: RUST_LOG, value: info}
          resources:
            requests: {cpu: "1", memory: 256Mi}
            limits: {cpu: "1", memory: 1Gi}
          securityContext:
            allowPrivilegeEscalation: false
            capabilities: {drop: ["ALL"]}
          volumeMounts:
            - {name: results, mountPath: /data/results}
      volumes:
        - name: results
          persistentVolumeClaim: {claimName: paprl-results}
