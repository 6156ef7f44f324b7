# One world: an environment server (its Service is the world's address) and its objects, one
# Deployment per class whose replica count is the number of objects of that class. For more
# worlds, copy this file with another name (world-1, …) or generate it with kustomize's
# nameSuffix; every world shares the one registry.
apiVersion: v1
kind: Service
metadata:
  name: paprl-env-world-0
  labels: {app.kubernetes.io/name: paprl, app.kubernetes.io/component: env, paprl/world: world-0}
spec:
  selector: {app.kubernetes.io/name: paprl, app.kubernetes.io/component: env, paprl/world: world-0}
  ports:
    - {name: grpc, port: 50051, targetPort: grpc}
    # The live viewer: `kubectl port-forward service/paprl-env-world-0 8080` and open
    # http://127.0.0.1:8080/.
    - {name: viewer, port: 8080, targetPort: viewer}
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: paprl-env-world-0
  labels: {app.kubernetes.io/name: paprl, app.kubernetes.io/component: env, paprl/world: world-0}
spec:
  # One env per world: a world is one episode loop.
  replicas: 1
  strategy: {type: Recreate}
  selector:
    matchLabels: {app.kubernetes.io/name: paprl, app.kubernetes.io/component: env, paprl/world: world-0}
  template:
    metadata:
      labels: {app.kubernetes.io/name: paprl, app.kubernetes.io/component: env, paprl/world: world-0}
    spec:
      securityContext: {runAsNonRoot: true, runAsUser: 10001, runAsGroup: 10001}
      containers:
        - name: env
          image: paprl:local
          imagePullPolicy: IfNotPresent
          command: ["paprl-env"]
          env:
            - {name: PAPRL_LISTEN, value: "0.0.0.0:50051"}
            - {name: PAPRL_SCENE, value: mixed}
            - {name: PAPRL_AUTORUN, value: "true"}
            - {name: PAPRL_EPISODE_INTERVAL_MS, value: "0"}
            - {name: PAPRL_SEED, value: "0"}
            - {name: PAPRL_HTTP, value: "0.0.0.0:8080"}
            - {name: RUST_LOG, value: info}
          ports:
            - {name: grpc, containerPort: 50051}
            - {name: viewer, containerPort: 8080}
          readinessProbe:
            grpc: {port: 50051}
            periodSeconds: 5
          livenessProbe:
            grpc: {port: 50051}
            periodSeconds: 10
          resources:
            requests: {cpu: 500m, memory: 64Mi}
            limits: {cpu: "1", memory: 256Mi}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: {drop: ["ALL"]}
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: paprl-rotating-wall-world-0
  labels: {app.kubernetes.io/name: paprl, app.kubernetes.io/component: agent, paprl/world: world-0, paprl/class: rotating-wall}
spec:
  replicas: 2
  selector:
    matchLabels: {app.kubernetes.io/name: paprl, app.kubernetes.io/component: agent, paprl/world: world-0, paprl/class: rotating-wall}
  template:
    metadata:
      labels: {app.kubernetes.io/name: paprl, app.kubernetes.io/component: agent, paprl/world: world-0, paprl/class: rotating-wall}
    spec:
      securityContext: {runAsNonRoot: true, runAsUser: 10001, runAsGroup: 10001}
      # SIGTERM makes the agent leave its world; the object goes at the next episode boundary.
      terminationGracePeriodSeconds: 15
      containers:
        - name: agent
          image: paprl:local
          imagePullPolicy: IfNotPresent
          command: ["paprl-agent"]
          env:
            - name: POD_IP
              valueFrom: {fieldRef: {fieldPath: status.podIP}}
            - {name: PAPRL_LISTEN, value: "0.0.0.0:50060"}
            # The env dials each object at its own pod.
            - {name: PAPRL_ADVERTISE, value: "$(POD_IP):50060"}
            - {name: PAPRL_ENV, value: "paprl-env-world-0:50051"}
            - {name: PAPRL_REGISTRY, value: "paprl-registry:50052"}
            - {name: PAPRL_CLASS, value: rotating-wall}
            - {name: PAPRL_METHOD, value: pap}
            - {name: PAPRL_REJOIN, value: "true"}
            - {name: RUST_LOG, value: info}
          ports:
            - {name: grpc, containerPort: 50060}
          readinessProbe:
            grpc: {port: 50060}
            periodSeconds: 5
          livenessProbe:
            grpc: {port: 50060}
            periodSeconds: 10
          resources:
            # One decision scores 10,000 candidates on one core.
            requests: {cpu: 250m, memory: 128Mi}
            limits: {cpu: "1", memory: 512Mi}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: {drop: ["ALL"]}
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: paprl-arc-wall-world-0
  labels: {app.kubernetes.io/name: paprl, app.kubernetes.io/component: agent, paprl/world: world-0, paprl/class: arc-wall}
spec:
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: paprl, app.kubernetes.io/component: agent, paprl/world: world-0, paprl/class: arc-wall}
  template:
    metadata:
      labels: {app.kubernetes.io/name: paprl, app.kubernetes.io/component: agent, paprl/world: world-0, paprl/class: arc-wall}
    spec:
      securityContext: {runAsNonRoot: true, runAsUser: 10001, runAsGroup: 10001}
      terminationGracePeriodSeconds: 15
      containers:
        - name: agent
          image: paprl:local
          imagePullPolicy: IfNotPresent
          command: ["paprl-agent"]
          env:
            - name: POD_IP
              valueFrom: {fieldRef: {fieldPath: status.podIP}}
            - {name: PAPRL_LISTEN, value: "0.0.0.0:50060"}
            - {name: PAPRL_ADVERTISE, value: "$(POD_IP):50060"}
            - {name: PAPRL_ENV, value: "paprl-env-world-0:50051"}
            - {name: PAPRL_REGISTRY, value: "paprl-registry:50052"}
            - {name: PAPRL_CLASS, value: arc-wall}
            - {name: PAPRL_METHOD, value: pap}
            - {name: PAPRL_REJOIN, value: "true"}
            - {name: RUST_LOG, value: info}
          ports:
            - {name: grpc, containerPort: 50060}
          readinessProbe:
            grpc: {port: 50060}
            periodSeconds: 5
          livenessProbe:
            grpc: {port: 50060}
            periodSeconds: 10
          resources:
            requests: {cpu: 250m, memory: 128Mi}
            limits: {cpu: "1", memory: 512Mi}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: {drop: ["ALL"]}
