# The class registry: one per store, so one replica, its store on a PersistentVolumeClaim (or
# an S3 bucket: PAPRL_STORE=s3://bucket/prefix with AWS_REGION, AWS_ENDPOINT_URL for another
# S3-compatible server, and AWS_ACCESS_KEY_ID / AWS_SECRET_ACCESS_KEY from a Secret). Every world
# of the cluster shares it: objects of a class inherit across worlds.
apiVersion: v1
kind: Service
metadata:
  name: paprl-registry
  labels: {app.kubernetes.io/name: paprl, app.kubernetes.io/component: registry}
spec:
  selector: {app.kubernetes.io/name: paprl, app.kubernetes.io/component: registry}
  ports:
    - {name: grpc, port: 50052, targetPort: grpc}
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: paprl-registry
  labels: {app.kubernetes.io/name: paprl, app.kubernetes.io/component: registry}
spec:
  serviceName: paprl-registry
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: paprl, app.kubernetes.io/component: registry}
  template:
    metadata:
      labels: {app.kubernetes.io/name: paprl, app.kubernetes.io/component: registry}
    spec:
      securityContext: {runAsNonRoot: true, runAsUser: 10001, runAsGroup: 10001, fsGroup: 10001}
      terminationGracePeriodSeconds: 15
      containers:
        - name: registry
          image: paprl:local
          imagePullPolicy: IfNotPresent
          command: ["paprl-registry"]
          env:
            - {name: PAPRL_LISTEN, value: "0.0.0.0:50052"}
            - {name: PAPRL_STORE, value: /data/registry}
            - {name: RUST_LOG, value: info}
          ports:
            - {name: grpc, containerPort: 50052}
          readinessProbe:
            grpc: {port: 50052}
            periodSeconds: 5
          livenessProbe:
            grpc: {port: 50052}
            periodSeconds: 10
            failureThreshold: 3
          resources:
            requests: {cpu: 100m, memory: 64Mi}
            limits: {cpu: "1", memory: 512Mi}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: {drop: ["ALL"]}
          volumeMounts:
            - {name: store, mountPath: /data/registry}
  volumeClaimTemplates:
    - metadata:
        name: store
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests: {storage: 1Gi}
