# The shared token as a Secret: the shape deploy/k8s/radbake.yaml expects
# (name radbake-token, key token). Its value here is a placeholder that
# radbake refuses (shorter than 16 bytes), so that a forgotten replacement
# stops the pods rather than running with a token everyone knows.
#
# Rather than editing this file, create the real one from a random token:
#
#   head -c 32 /dev/urandom | base64 > token; chmod 600 token
#   kubectl -n radbake create secret generic radbake-token --from-file=token=./token
#
# (after kubectl apply -f deploy/k8s/radbake.yaml has made the namespace).
apiVersion: v1
kind: Secret
metadata:
  name: radbake-token
  namespace: radbake
  labels:
    app.kubernetes.io/name: radbake
type: Opaque
stringData:
  token: CHANGE-ME
