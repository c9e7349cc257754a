# radbake on Kubernetes: one coordinator (a StatefulSet of 1 with its job
# store on a volume), a Service in front of it, and a Deployment of workers
# to scale. See deploy/README.md, "Kubernetes".
#
#   kubectl apply -f deploy/k8s/radbake.yaml
#   kubectl -n radbake create secret generic radbake-token --from-file=token=./token
#   kubectl -n radbake scale deployment/radbake-worker --replicas=8
#
# The token Secret is not in this file (deploy/k8s/token-secret.yaml shows
# its shape): applying this file again must not overwrite the real token.
#
# The image is deploy/Containerfile's, pushed where the cluster pulls from;
# replace "radbake:latest" below by that name (every image: line).
#
# Why the token is copied by an init container: a Secret volume's files are
# root's; with fsGroup they become group-readable (defaultMode 0400 turns
# into 0440), and the binaries warn about a token readable by its group.
# The init container, running as the radbake user, copies it into a memory
# volume as a file of its own with mode 0400.
apiVersion: v1
kind: Namespace
metadata:
  name: radbake
---
# Workers and the CLI reach the coordinator at radbake:7733 (or
# radbake.radbake.svc:7733 from another namespace). A ClusterIP keeps one
# address while the coordinator's pod moves; workers resolve it again on
# every reconnect anyway.
apiVersion: v1
kind: Service
metadata:
  name: radbake
  namespace: radbake
  labels:
    app.kubernetes.io/name: radbake
    app.kubernetes.io/component: server
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: radbake
    app.kubernetes.io/component: server
  ports:
    - name: radbake
      port: 7733
      targetPort: 7733
      protocol: TCP
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: radbake-server
  namespace: radbake
  labels:
    app.kubernetes.io/name: radbake
    app.kubernetes.io/component: server
spec:
  # One coordinator owns the job store: never more than one replica. A
  # StatefulSet, not a Deployment, because it never runs two pods of one
  # identity (a rolling update would), so two coordinators never open
  # the database together.
  replicas: 1
  serviceName: radbake
  selector:
    matchLabels:
      app.kubernetes.io/name: radbake
      app.kubernetes.io/component: server
  template:
    metadata:
      labels:
        app.kubernetes.io/name: radbake
        app.kubernetes.io/component: server
    spec:
      # SIGTERM lets the coordinator finish its checkpoint and close the
      # store; a large job's checkpoint may take a while.
      terminationGracePeriodSeconds: 120
      securityContext:
        # the image's radbake user (deploy/Containerfile)
        runAsUser: 7733
        runAsGroup: 7733
        runAsNonRoot: true
        # the volume and the Secret's files get this group
        fsGroup: 7733
      initContainers:
        - name: token
          image: radbake:latest
          imagePullPolicy: IfNotPresent
          # the entrypoint runs anything but server/worker as a command
          args: ["install", "-m", "400", "/etc/radbake/secret/token", "/run/radbake/token"]
          volumeMounts:
            - name: token-secret
              mountPath: /etc/radbake/secret
              readOnly: true
            - name: token
              mountPath: /run/radbake
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
      containers:
        - name: server
          image: radbake:latest
          imagePullPolicy: IfNotPresent
          # Every flag spelled out (rather than the entrypoint's "server"
          # defaults) so that kubectl describe shows what runs.
          args:
            - radbake-server
            - --listen
            - 0.0.0.0:7733
            - --db
            - /var/lib/radbake/radbake.db
            - --token-file
            - /run/radbake/token
          ports:
            - name: radbake
              containerPort: 7733
              protocol: TCP
          # The store opens (and a crashed checkpoint is rolled back)
          # before the port listens: give it time before liveness counts.
          startupProbe:
            tcpSocket:
              port: 7733
            periodSeconds: 2
            failureThreshold: 150
          readinessProbe:
            tcpSocket:
              port: 7733
            periodSeconds: 5
          livenessProbe:
            tcpSocket:
              port: 7733
            periodSeconds: 20
            failureThreshold: 3
          resources:
            # The coordinator prepares each job (scene, BSP, PVS) and holds
            # the solver's state; --prepare-memory defaults to half of what
            # the machine has, so set it below the limit for big levels.
            requests:
              cpu: "1"
              memory: 2Gi
            limits:
              memory: 8Gi
          volumeMounts:
            - name: state
              mountPath: /var/lib/radbake
            - name: token
              mountPath: /run/radbake
              readOnly: true
            # SQLite's temporary files (large sorts) with a read-only root
            - name: tmp
              mountPath: /tmp
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
      volumes:
        - name: token-secret
          secret:
            secretName: radbake-token
            defaultMode: 0400
            items:
              - key: token
                path: token
        - name: token
          emptyDir:
            medium: Memory
            sizeLimit: 1Mi
        - name: tmp
          emptyDir: {}
  # The job store: SQLite wants a local-semantics disk (not NFS), mounted
  # by one node at a time.
  volumeClaimTemplates:
    - metadata:
        name: state
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests:
            storage: 20Gi
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: radbake-worker
  namespace: radbake
  labels:
    app.kubernetes.io/name: radbake
    app.kubernetes.io/component: worker
spec:
  # kubectl -n radbake scale deployment/radbake-worker --replicas=N
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: radbake
      app.kubernetes.io/component: worker
  template:
    metadata:
      labels:
        app.kubernetes.io/name: radbake
        app.kubernetes.io/component: worker
    spec:
      # A worker stops at once on SIGTERM; the share it was computing is
      # redone by the others, so no preStop hook is needed.
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsUser: 7733
        runAsGroup: 7733
        runAsNonRoot: true
        fsGroup: 7733
      affinity:
        # Spread workers over nodes: two on one node share its cores.
        podAntiAffinity:
          preferredDuringSchedulingIgnoredDuringExecution:
            - weight: 100
              podAffinityTerm:
                topologyKey: kubernetes.io/hostname
                labelSelector:
                  matchLabels:
                    app.kubernetes.io/name: radbake
                    app.kubernetes.io/component: worker
      initContainers:
        - name: token
          image: radbake:latest
          imagePullPolicy: IfNotPresent
          args: ["install", "-m", "400", "/etc/radbake/secret/token", "/run/radbake/token"]
          volumeMounts:
            - name: token-secret
              mountPath: /etc/radbake/secret
              readOnly: true
            - name: token
              mountPath: /run/radbake
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
      containers:
        - name: worker
          image: radbake:latest
          imagePullPolicy: IfNotPresent
          env:
            # The worker counts the node's cores, not the container's
            # share: its threads follow the CPU limit instead (rounded up).
            - name: RADBAKE_THREADS
              valueFrom:
                resourceFieldRef:
                  containerName: worker
                  resource: limits.cpu
                  divisor: "1"
            # the name radbake workers lists
            - name: POD_NAME
              valueFrom:
                fieldRef:
                  fieldPath: metadata.name
          # $(VAR) is expanded by Kubernetes from env above.
          args:
            - worker
            - --server
            - radbake:7733
            - --token-file
            - /run/radbake/token
            - --threads
            - $(RADBAKE_THREADS)
            - --name
            - $(POD_NAME)
          resources:
            requests:
              cpu: "4"
              memory: 2Gi
            limits:
              cpu: "4"
              memory: 4Gi
          volumeMounts:
            - name: token
              mountPath: /run/radbake
              readOnly: true
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
      volumes:
        - name: token-secret
          secret:
            secretName: radbake-token
            defaultMode: 0400
            items:
              - key: token
                path: token
        - name: token
          emptyDir:
            medium: Memory
            sizeLimit: 1Mi
