#!/usr/bin/env python3
"""deploy-check.py - the facts about deploy/k8s/ that no Kubernetes schema
knows, checked from the manifests themselves (run by tests/test-deploy.c).

  deploy-check.py SERVER_HELP WORKER_HELP CONTAINERFILE MANIFEST...

SERVER_HELP and WORKER_HELP are the --help texts of radbake-server and
radbake-worker. Prints one line per failed fact and exits 1, or "ok" and 0.
"""
import posixpath
import re
import sys

import yaml

fails = []


def fail(msg):
    fails.append(msg)


def flags_of(help_text):
    return set(re.findall(r"(?<![\w-])(--[a-z][a-z0-9-]*)", help_text))


def under(path, mount):
    """path lies inside the directory mount (not beside it)"""
    return posixpath.normpath(path).startswith(posixpath.normpath(mount).rstrip("/") + "/")


def opt(args, flag):
    """the value after flag in args, or None"""
    for i, a in enumerate(args):
        if a == flag and i + 1 < len(args):
            return args[i + 1]
        if a.startswith(flag + "="):
            return a[len(flag) + 1:]
    return None


def main(argv):
    if len(argv) < 5:
        print(__doc__, file=sys.stderr)
        return 2
    helps = {"radbake-server": flags_of(open(argv[1]).read()),
             "radbake-worker": flags_of(open(argv[2]).read())}
    m = re.search(r"useradd\b.*--uid (\d+)", open(argv[3]).read())
    image_uid = int(m.group(1)) if m else None
    if image_uid is None:
        fail("Containerfile: no useradd --uid: the pods' runAsUser cannot be checked")

    docs = []
    for path in argv[4:]:
        with open(path) as f:
            docs += [d for d in yaml.safe_load_all(f) if d]
    by_kind = {}
    for d in docs:
        by_kind.setdefault(d["kind"], {})[d["metadata"]["name"]] = d

    secrets = by_kind.get("Secret", {})
    services = by_kind.get("Service", {})
    sts = by_kind.get("StatefulSet", {}).get("radbake-server")
    dep = by_kind.get("Deployment", {}).get("radbake-worker")
    if not sts:
        fail("no StatefulSet radbake-server")
    if not dep:
        fail("no Deployment radbake-worker")
    svc = services.get("radbake")
    if not svc:
        fail("no Service radbake")
    if fails:
        return report()
    svc_ports = [p.get("targetPort", p["port"]) for p in svc["spec"]["ports"]]
    svc_port = svc["spec"]["ports"][0]["port"]

    # One coordinator owns the job store.
    if sts["spec"].get("replicas") != 1:
        fail("StatefulSet radbake-server: replicas %r, must be 1" % sts["spec"].get("replicas"))
    if sts["spec"].get("serviceName") not in services:
        fail("StatefulSet radbake-server: serviceName %r is no Service" % sts["spec"].get("serviceName"))
    claims = {c["metadata"]["name"]: c for c in sts["spec"].get("volumeClaimTemplates", [])}
    for name, c in claims.items():
        if c["spec"].get("accessModes") != ["ReadWriteOnce"]:
            fail("volumeClaimTemplate %s: accessModes %r, must be [ReadWriteOnce]" % (name, c["spec"].get("accessModes")))

    for kind, obj in (("StatefulSet", sts), ("Deployment", dep)):
        where = "%s %s" % (kind, obj["metadata"]["name"])
        tmpl = obj["spec"]["template"]
        labels = tmpl["metadata"].get("labels", {})
        sel = obj["spec"]["selector"]["matchLabels"]
        if any(labels.get(k) != v for k, v in sel.items()):
            fail("%s: selector %r does not match the pod labels %r" % (where, sel, labels))
        check_pod(where, tmpl["spec"], claims if obj is sts else {}, helps, secrets, image_uid)

    # The Service sends to the coordinator's pods, on the port it listens on.
    spod = sts["spec"]["template"]
    ssel = svc["spec"].get("selector", {})
    if not ssel or any(spod["metadata"]["labels"].get(k) != v for k, v in ssel.items()):
        fail("Service radbake: selector %r does not select the coordinator's pods" % ssel)
    server = container(spod["spec"], "radbake-server")
    listen = opt(server["args"], "--listen") if server else None
    if not listen or not listen.startswith("0.0.0.0:"):
        fail("radbake-server: --listen %r, want 0.0.0.0:PORT (reachable from the other pods)" % listen)
    else:
        port = int(listen.rsplit(":", 1)[1])
        if port not in svc_ports:
            fail("Service radbake targets %r, the coordinator listens on %d" % (svc_ports, port))
        for probe in ("startupProbe", "readinessProbe", "livenessProbe"):
            p = server.get(probe)
            if not p or p.get("tcpSocket", {}).get("port") != port:
                fail("radbake-server: %s is not a tcpSocket on %d" % (probe, port))
        db = opt(server["args"], "--db")
        mounts = [vm["mountPath"] for vm in server.get("volumeMounts", []) if vm["name"] in claims]
        if not db or not any(under(db, mp) for mp in mounts):
            fail("radbake-server: --db %r is not on the claimed volume (mounted at %r)" % (db, mounts))

    worker = container(dep["spec"]["template"]["spec"], "radbake-worker")
    target = opt(worker["args"], "--server") if worker else None
    host, _, wport = (target or "").rpartition(":")
    if host.split(".")[0] != "radbake" or wport != str(svc_port):
        fail("radbake-worker: --server %r, want radbake:%d (the Service)" % (target, svc_port))
    threads = opt(worker["args"], "--threads") if worker else None
    m = re.fullmatch(r"\$\((\w+)\)", threads or "")
    env = {e["name"]: e for e in worker.get("env", [])} if worker else {}
    ref = env.get(m.group(1), {}).get("valueFrom", {}).get("resourceFieldRef") if m else None
    if not ref or ref.get("resource") != "limits.cpu" or ref.get("containerName") != worker["name"]:
        fail("radbake-worker: --threads %r does not come from its own limits.cpu" % threads)
    elif "cpu" not in worker.get("resources", {}).get("limits", {}):
        fail("radbake-worker: --threads follows limits.cpu but the container sets none (it would be the node's)")
    aff = dep["spec"]["template"]["spec"].get("affinity", {}).get("podAntiAffinity", {})
    terms = [t["podAffinityTerm"] for t in aff.get("preferredDuringSchedulingIgnoredDuringExecution", [])]
    wl = dep["spec"]["template"]["metadata"]["labels"]
    if not any(t.get("topologyKey") == "kubernetes.io/hostname" and
               all(wl.get(k) == v for k, v in t["labelSelector"]["matchLabels"].items()) for t in terms):
        fail("Deployment radbake-worker: no preferred anti-affinity spreading its pods over hosts")
    return report()


def container(spec, binary):
    """the container of spec whose command runs binary (through the entrypoint)"""
    for c in spec.get("containers", []):
        if which(c) == binary:
            return c
    fail("no container runs %s" % binary)
    return None


def which(c):
    """what the image's entrypoint (deploy/container-entrypoint.sh) runs for c's args"""
    if c.get("command"):
        return None  # the entrypoint replaced: not this image's way
    args = c.get("args", [])
    role = args[0] if args else "worker"
    return {"server": "radbake-server", "worker": "radbake-worker"}.get(role, role)


def check_pod(where, spec, claims, helps, secrets, image_uid):
    sc = spec.get("securityContext", {})
    for k in ("runAsUser", "runAsGroup", "fsGroup"):
        if sc.get(k) != image_uid:
            fail("%s: securityContext.%s %r, the image's radbake user is %r" % (where, k, sc.get(k), image_uid))
    vols = {v["name"]: v for v in spec.get("volumes", [])}
    for name in claims:
        vols.setdefault(name, {"name": name, "claim": True})

    # Secret volumes: the Secret and its key exist; mode owner-only.
    for v in vols.values():
        s = v.get("secret")
        if not s:
            continue
        sec = secrets.get(s.get("secretName"))
        if not sec:
            fail("%s: volume %s names Secret %r, which is not defined" % (where, v["name"], s.get("secretName")))
            continue
        keys = set(sec.get("data", {})) | set(sec.get("stringData", {}))
        for it in s.get("items", []):
            if it["key"] not in keys:
                fail("%s: volume %s takes key %r, Secret %s has %r" % (where, v["name"], it["key"], sec["metadata"]["name"], sorted(keys)))
        if s.get("defaultMode") != 0o400:
            fail("%s: volume %s defaultMode %s, want 0400" % (where, v["name"], oct(s["defaultMode"]) if isinstance(s.get("defaultMode"), int) else repr(s.get("defaultMode"))))

    def files_of(c):
        """{path: (volume, key or None)} of what c's mounts show"""
        out = {}
        for vm in c.get("volumeMounts", []):
            v = vols.get(vm["name"])
            if not v:
                fail("%s: container %s mounts %r, which is no volume" % (where, c["name"], vm["name"]))
                continue
            out[vm["mountPath"]] = v
        return out

    # What each init container copies where (install SRC DEST from a Secret).
    copies = {}
    for c in spec.get("initContainers", []):
        args = c.get("args", [])
        if args[:1] != ["install"] or len(args) < 3:
            continue
        src, dst = args[-2], args[-1]
        mounts = files_of(c)
        sv = [(mp, v) for mp, v in mounts.items() if under(src, mp) and "secret" in v]
        dv = [(mp, v) for mp, v in mounts.items() if under(dst, mp) and "emptyDir" in v]
        if not sv:
            fail("%s: init container %s copies %r, which is on no Secret mount" % (where, c["name"], src))
            continue
        mp, v = sv[0]
        items = {it["path"]: it["key"] for it in v["secret"].get("items", [])}
        rel = posixpath.relpath(src, mp)
        if rel not in items:
            fail("%s: init container %s copies %r, Secret volume %s shows %r" % (where, c["name"], src, v["name"], sorted(items)))
        if not dv:
            fail("%s: init container %s writes %r, which is on no emptyDir mount" % (where, c["name"], dst))
            continue
        if opt(args, "-m") not in ("400", "600", "0400", "0600"):
            fail("%s: init container %s copies the token with mode %r, want 400 or 600" % (where, c["name"], opt(args, "-m")))
        copies[(dv[0][1]["name"], posixpath.relpath(dst, dv[0][0]))] = src

    for c in spec.get("containers", []):
        binary = which(c)
        if binary not in helps:
            fail("%s: container %s runs %r, not radbake-server or radbake-worker" % (where, c["name"], binary))
            continue
        args = c.get("args", [])
        env = {e["name"] for e in c.get("env", [])}
        for a in args:
            if a.startswith("--") and a.split("=")[0] not in helps[binary]:
                fail("%s: %s has no flag %s (see its --help)" % (where, binary, a))
            for var in re.findall(r"\$\((\w+)\)", a):
                if var not in env:
                    fail("%s: %s's argument %r names $(%s), not in its env" % (where, binary, a, var))
        # The token: the file the binary reads is the Secret's (mounted) or
        # the init container's private copy of it.
        tok = opt(args, "--token-file")
        if not tok:
            fail("%s: %s has no --token-file" % (where, binary))
            continue
        hits = [(mp, v) for mp, v in files_of(c).items() if under(tok, mp)]
        if not hits:
            fail("%s: %s --token-file %r is on no mount" % (where, binary, tok))
            continue
        mp, v = hits[0]
        rel = posixpath.relpath(tok, mp)
        if "secret" in v:
            if rel not in {it["path"] for it in v["secret"].get("items", [])}:
                fail("%s: %s --token-file %r: Secret volume %s has no such item" % (where, binary, tok, v["name"]))
        elif (v["name"], rel) not in copies:
            fail("%s: %s --token-file %r: no init container copies the Secret there" % (where, binary, tok))


def report():
    for f in fails:
        print("deploy-check: " + f)
    if fails:
        return 1
    print("ok")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
