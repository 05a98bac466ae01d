# Plain manifests of the Kubernetes deployment (applied by kustomization.yaml): the user code
# deployment (gRPC server of orchestration.k8s: the same assets, every step a Kubernetes Job), the
# Dagster webserver and daemon, the query API, and what runs need: a service account allowed to
# manage Jobs, shared volumes, the environment. Postgres is the operator's (a managed database):
# its host is in ConfigMap openego-env, its password in Secret openego-postgres, key
# postgresql-password (the key K8sRunLauncher's postgres_password_secret reads).
# Image: the repository's Dockerfile, built and pushed as openego-platform:latest.
apiVersion: v1
kind: Namespace
metadata:
  name: openego
---
apiVersion: v1
kind: ServiceAccount
metadata:
  name: openego-dagster
  namespace: openego
---
# What K8sRunLauncher and k8s_job_executor do: create and watch Jobs, read their pods and logs.
apiVersion: rbac.authorization.k8s.io/v1
kind: Role
metadata:
  name: openego-dagster
  namespace: openego
rules:
  - apiGroups: ["batch"]
    resources: ["jobs", "jobs/status"]
    verbs: ["create", "delete", "get", "list", "watch", "patch", "update"]
  - apiGroups: [""]
    resources: ["pods", "pods/log", "pods/status", "events"]
    verbs: ["get", "list", "watch"]
---
apiVersion: rbac.authorization.k8s.io/v1
kind: RoleBinding
metadata:
  name: openego-dagster
  namespace: openego
roleRef:
  apiGroup: rbac.authorization.k8s.io
  kind: Role
  name: openego-dagster
subjects:
  - kind: ServiceAccount
    name: openego-dagster
    namespace: openego
---
apiVersion: v1
kind: ConfigMap
metadata:
  name: openego-env
  namespace: openego
data:
  DAGSTER_HOME: /opt/dagster/home
  DAGSTER_POSTGRES_HOST: postgres.openego.svc.cluster.local
  DAGSTER_POSTGRES_PORT: "5432"
  DAGSTER_POSTGRES_USER: dagster
  DAGSTER_POSTGRES_DB: dagster
  # The warehouse; its openego.yaml lists the sources under /datasets (docs/configuration.md).
  OPENEGO_DATA_DIR: /data
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: openego-data
  namespace: openego
spec:
  accessModes: ["ReadWriteMany"]
  resources:
    requests:
      storage: 2Ti
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: openego-datasets
  namespace: openego
spec:
  accessModes: ["ReadOnlyMany"]
  resources:
    requests:
      storage: 20Ti
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: openego-user-code
  namespace: openego
  labels: {app.kubernetes.io/name: openego, app.kubernetes.io/component: user-code}
spec:
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: openego, app.kubernetes.io/component: user-code}
  template:
    metadata:
      labels: {app.kubernetes.io/name: openego, app.kubernetes.io/component: user-code}
    spec:
      serviceAccountName: openego-dagster
      containers:
        - name: user-code
          image: openego-platform:latest
          command: ["dagster", "api", "grpc", "-m", "orchestration.k8s", "-h", "0.0.0.0", "-p", "4000"]
          env:
            # The image runs and steps are launched with.
            - name: DAGSTER_CURRENT_IMAGE
              value: openego-platform:latest
            - name: DAGSTER_PG_PASSWORD
              valueFrom:
                secretKeyRef: {name: openego-postgres, key: postgresql-password}
          envFrom:
            - configMapRef: {name: openego-env}
          ports:
            - containerPort: 4000
          readinessProbe:
            exec:
              command: ["dagster", "api", "grpc-health-check", "-p", "4000"]
            periodSeconds: 20
            timeoutSeconds: 10
          volumeMounts:
            - {name: dagster-instance, mountPath: /opt/dagster/home}
            - {name: openego-data, mountPath: /data}
            - {name: openego-datasets, mountPath: /datasets, readOnly: true}
      volumes:
        - name: dagster-instance
          configMap: {name: dagster-instance}
        - name: openego-data
          persistentVolumeClaim: {claimName: openego-data}
        - name: openego-datasets
          persistentVolumeClaim: {claimName: openego-datasets}
---
apiVersion: v1
kind: Service
metadata:
  name: openego-user-code
  namespace: openego
spec:
  selector: {app.kubernetes.io/name: openego, app.kubernetes.io/component: user-code}
  ports:
    - {name: grpc, port: 4000, targetPort: 4000}
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: openego-webserver
  namespace: openego
  labels: {app.kubernetes.io/name: openego, app.kubernetes.io/component: webserver}
spec:
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: openego, app.kubernetes.io/component: webserver}
  template:
    metadata:
      labels: {app.kubernetes.io/name: openego, app.kubernetes.io/component: webserver}
    spec:
      serviceAccountName: openego-dagster
      containers:
        - name: webserver
          image: openego-platform:latest
          command: ["dagster-webserver", "-h", "0.0.0.0", "-p", "3000", "-w", "/opt/dagster/home/workspace.yaml"]
          env:
            - name: DAGSTER_PG_PASSWORD
              valueFrom:
                secretKeyRef: {name: openego-postgres, key: postgresql-password}
          envFrom:
            - configMapRef: {name: openego-env}
          ports:
            - containerPort: 3000
          readinessProbe:
            httpGet: {path: /server_info, port: 3000}
            periodSeconds: 20
          volumeMounts:
            - {name: dagster-instance, mountPath: /opt/dagster/home}
      volumes:
        - name: dagster-instance
          configMap: {name: dagster-instance}
---
apiVersion: v1
kind: Service
metadata:
  name: openego-webserver
  namespace: openego
spec:
  selector: {app.kubernetes.io/name: openego, app.kubernetes.io/component: webserver}
  ports:
    - {name: http, port: 3000, targetPort: 3000}
---
# Schedules, sensors and the run queue; exactly one.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: openego-daemon
  namespace: openego
  labels: {app.kubernetes.io/name: openego, app.kubernetes.io/component: daemon}
spec:
  replicas: 1
  strategy: {type: Recreate}
  selector:
    matchLabels: {app.kubernetes.io/name: openego, app.kubernetes.io/component: daemon}
  template:
    metadata:
      labels: {app.kubernetes.io/name: openego, app.kubernetes.io/component: daemon}
    spec:
      serviceAccountName: openego-dagster
      containers:
        - name: daemon
          image: openego-platform:latest
          command: ["dagster-daemon", "run", "-w", "/opt/dagster/home/workspace.yaml"]
          env:
            - name: DAGSTER_PG_PASSWORD
              valueFrom:
                secretKeyRef: {name: openego-postgres, key: postgresql-password}
          envFrom:
            - configMapRef: {name: openego-env}
          volumeMounts:
            - {name: dagster-instance, mountPath: /opt/dagster/home}
      volumes:
        - name: dagster-instance
          configMap: {name: dagster-instance}
---
# The query API over the same warehouse (behind the cluster's TLS ingress, never plain HTTP outside).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: openego-api
  namespace: openego
  labels: {app.kubernetes.io/name: openego, app.kubernetes.io/component: api}
spec:
  replicas: 2
  selector:
    matchLabels: {app.kubernetes.io/name: openego, app.kubernetes.io/component: api}
  template:
    metadata:
      labels: {app.kubernetes.io/name: openego, app.kubernetes.io/component: api}
    spec:
      containers:
        - name: api
          image: openego-platform:latest
          command: ["openego", "serve", "--host", "0.0.0.0", "--port", "8000", "--data-dir", "/data"]
          env:
            # Replicas share the cursor secret (docs/api.md).
            - name: OPENEGO_API_CURSOR_SECRET
              valueFrom:
                secretKeyRef: {name: openego-api, key: cursor-secret}
          envFrom:
            - configMapRef: {name: openego-env}
          ports:
            - containerPort: 8000
          readinessProbe:
            httpGet: {path: /healthz, port: 8000}
            periodSeconds: 10
          volumeMounts:
            - {name: openego-data, mountPath: /data}
      volumes:
        - name: openego-data
          persistentVolumeClaim: {claimName: openego-data}
---
apiVersion: v1
kind: Service
metadata:
  name: openego-api
  namespace: openego
spec:
  selector: {app.kubernetes.io/name: openego, app.kubernetes.io/component: api}
  ports:
    - {name: http, port: 8000, targetPort: 8000}
