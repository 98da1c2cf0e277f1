"""deploy/k8s: the kustomize overlays render, and every container's environment is accepted by its
service's settings class (as tests/test_deploy.py checks compose). Needs ``kubectl`` (its built-in
kustomize); skipped where it is absent.
"""

import re
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml

from swarmtrack_shared.settings import build_settings
from test_deploy import settings_class

ROOT = Path(__file__).resolve().parents[1]
OVERLAYS = ("cpu", "gpu", "postgres", "postgres-external")
STAGES = {"camera", "detector", "triangulator", "tracker", "api"}
KUBECTL = shutil.which("kubectl")
pytestmark = pytest.mark.skipif(KUBECTL is None, reason="kubectl not installed: cannot render deploy/k8s")


# What the Secrets hold, as the deploy comments tell the user to create them (other keys: a 16+ character key).
SECRET_VALUES = {"db-url": "postgresql://swarmtrack:secret@postgres:5432/swarmtrack"}


def secret_key(env_item: dict) -> str | None:
    return env_item.get("valueFrom", {}).get("secretKeyRef", {}).get("key")


def render(overlay: str) -> list[dict]:
    out = subprocess.run([KUBECTL, "kustomize", str(ROOT / "deploy" / "k8s" / "overlays" / overlay)],
                         check=True, capture_output=True, text=True, timeout=60).stdout
    return [doc for doc in yaml.safe_load_all(out) if doc]


RENDERED = {overlay: render(overlay) for overlay in OVERLAYS} if KUBECTL else {}


def objects(overlay: str, kind: str) -> dict[str, dict]:
    return {o["metadata"]["name"]: o for o in RENDERED[overlay] if o["kind"] == kind}


def container(workload: dict) -> dict:
    (only,) = workload["spec"]["template"]["spec"]["containers"]
    return only


@pytest.mark.parametrize("overlay", OVERLAYS)
def test_one_deployment_per_stage_and_a_router_statefulset(overlay):
    assert set(objects(overlay, "Deployment")) == STAGES
    router = objects(overlay, "StatefulSet")["router"]
    args = container(router)["args"]
    assert container(router)["image"].startswith("eclipse/zenoh:1.10") and "--no-multicast-scouting" in args
    assert "--cfg=transport/link/tx/lease:1000" in args
    services = objects(overlay, "Service")
    assert services["router"]["spec"]["ports"][0]["port"] == 7447 and router["spec"]["serviceName"] in services
    assert all(o["metadata"]["namespace"] == "swarmtrack" for o in RENDERED[overlay])


@pytest.mark.parametrize("overlay", OVERLAYS)
@pytest.mark.parametrize("stage", sorted(STAGES))
def test_stage_environment_is_accepted_by_its_settings(overlay, stage):
    spec = container(objects(overlay, "Deployment")[stage])
    env = {}
    for item in spec["env"]:
        env[item["name"]] = item.get("value", SECRET_VALUES.get(secret_key(item), "k8s-secret-value-of-16-plus-chars"))
    settings = build_settings(settings_class(stage), env)
    assert settings.bus.connect == ["tcp/router:7447"] and settings.bus.allow_remote
    assert settings.bus.lease_ms == 1000 and settings.bus.keep_alive == 4 and settings.bus.retry is not None
    assert not any(re.match(rf"SWARMTRACK_(?!{stage.upper()}_|WATCHDOG_S$)", name) for name in env), env


@pytest.mark.parametrize("overlay", OVERLAYS)
@pytest.mark.parametrize("stage", sorted(STAGES))
def test_probes_and_resource_requests(overlay, stage):
    spec = container(objects(overlay, "Deployment")[stage])
    assert {"cpu", "memory"} <= set(spec["resources"]["requests"])
    if stage == "api":
        assert spec["livenessProbe"]["httpGet"]["path"] == "/live"
        assert spec["readinessProbe"]["httpGet"]["path"] == "/ready"
    else:
        command = spec["livenessProbe"]["exec"]["command"]
        assert command[:3] == ["python", "-m", "swarmtrack_shared.healthcheck"]
        watchdog = {e["name"]: e.get("value") for e in spec["env"]}["SWARMTRACK_WATCHDOG_S"]
        assert float(watchdog) > float(command[4])  # the probe notices first; the watchdog then ends it


def test_detectors_scale_with_a_horizontal_pod_autoscaler():
    for overlay in OVERLAYS:
        (hpa,) = objects(overlay, "HorizontalPodAutoscaler").values()
        assert hpa["spec"]["scaleTargetRef"] == {"apiVersion": "apps/v1", "kind": "Deployment", "name": "detector"}
        assert hpa["spec"]["minReplicas"] >= 1 and hpa["spec"]["maxReplicas"] > hpa["spec"]["minReplicas"]


def test_gpu_overlay_gives_detectors_a_gpu_and_the_onnxruntime_gpu_image():
    gpu = container(objects("gpu", "Deployment")["detector"])
    cpu = container(objects("cpu", "Deployment")["detector"])
    assert gpu["resources"]["limits"]["nvidia.com/gpu"] == 1 and "nvidia.com/gpu" not in cpu["resources"]["limits"]
    assert gpu["image"].split(":")[0].endswith("swarmtrack-detector-gpu")
    assert not cpu["image"].split(":")[0].endswith("-gpu")
    env = {e["name"]: e.get("value") for e in gpu["env"]}
    assert '"execution_provider": "cuda"' in env["SWARMTRACK_DETECTOR_BACKEND"]
    for stage in STAGES - {"detector"}:  # only the detectors get GPUs
        assert "nvidia.com/gpu" not in container(objects("gpu", "Deployment")[stage])["resources"].get("limits", {})


def test_sqlite_overlays_run_one_api_with_its_volume():
    for overlay in ("cpu", "gpu"):
        api = objects(overlay, "Deployment")["api"]
        assert api["spec"]["replicas"] == 1 and api["spec"]["strategy"]["type"] == "Recreate"
        env = {e["name"]: e.get("value") for e in container(api)["env"]}
        assert env["SWARMTRACK_API_DB_PATH"].startswith("/data/") and "history" in objects(overlay, "PersistentVolumeClaim")


@pytest.mark.parametrize("overlay", ["postgres", "postgres-external"])
def test_postgres_overlays_run_two_api_replicas_on_a_dsn_from_a_secret(overlay):
    """Two replicas rolled one at a time, a disruption budget of one, the DSN from the Secret
    swarmtrack-history and no SQLite file or volume; overlays/postgres also runs the server."""
    api = objects(overlay, "Deployment")["api"]
    assert api["spec"]["replicas"] == 2 and api["spec"]["strategy"]["rollingUpdate"]["maxUnavailable"] == 0
    env = {e["name"]: e for e in container(api)["env"]}
    assert "SWARMTRACK_API_DB_PATH" not in env
    assert env["SWARMTRACK_API_DB_URL"]["valueFrom"]["secretKeyRef"] == {"name": "swarmtrack-history", "key": "db-url"}
    assert not container(api).get("volumeMounts") and not api["spec"]["template"]["spec"].get("volumes")
    assert "history" not in objects(overlay, "PersistentVolumeClaim")
    (pdb,) = objects(overlay, "PodDisruptionBudget").values()
    assert pdb["spec"]["minAvailable"] == 1 and pdb["spec"]["selector"]["matchLabels"] == {"app.kubernetes.io/name": "api"}
    postgres = objects(overlay, "StatefulSet").get("postgres")
    if overlay == "postgres-external":
        assert postgres is None and "postgres" not in objects(overlay, "Service")
        return
    server = container(postgres)
    assert server["image"].startswith("postgres:") and postgres["spec"]["volumeClaimTemplates"]
    server_env = {e["name"]: e for e in server["env"]}
    assert server_env["POSTGRES_PASSWORD"]["valueFrom"]["secretKeyRef"]["name"] == "swarmtrack-history"
    assert server["readinessProbe"]["exec"]["command"][0] == "pg_isready"
    assert objects(overlay, "Service")["postgres"]["spec"]["ports"][0]["port"] == 5432


# ---- several rigs (issue 29) -------------------------------------------------------------------
MULTIRIG = render("multirig") if KUBECTL else []


def test_multirig_overlay_runs_each_rigs_stages_and_the_fusion_with_selectors_of_their_own():
    deployments = {o["metadata"]["name"]: o for o in MULTIRIG if o["kind"] == "Deployment"}
    assert set(deployments) == STAGES | {f"{s}-rig1" for s in STAGES - {"api"}} | {"fusion"}
    # No Deployment's selector picks another's pods (rig0's and rig1's share app.kubernetes.io/name).
    for name, d in deployments.items():
        selector = d["spec"]["selector"]["matchLabels"]
        for other, o in deployments.items():
            labels = o["spec"]["template"]["metadata"]["labels"]
            assert (other == name) == (selector.items() <= labels.items()), (name, other)
    rig_of = {}
    for name, d in deployments.items():
        stage = name.removesuffix("-rig1")
        env = {e["name"]: e.get("value", SECRET_VALUES.get(secret_key(e), "k8s-secret-value-of-16-plus-chars"))
               for e in container(d)["env"]}
        settings = build_settings(settings_class(stage), env)
        assert settings.bus.connect == ["tcp/router:7447"] and settings.bus.lease_ms == 1000
        assert container(d)["image"].startswith("registry.example.com/swarmtrack-")
        if stage == "camera":
            assert settings.scenario == "crisscross_2rigs"
            rig_of[name] = settings.scenario_rig
        elif stage in ("detector", "triangulator", "tracker"):
            rig_of[name] = settings.rig_id
        elif stage == "fusion":
            assert settings.rigs == ["rig0", "rig1"]
    assert rig_of == {**{s: "rig0" for s in ("camera", "detector", "triangulator", "tracker")},
                      **{f"{s}-rig1": "rig1" for s in ("camera", "detector", "triangulator", "tracker")}}
    hpas = {o["spec"]["scaleTargetRef"]["name"] for o in MULTIRIG if o["kind"] == "HorizontalPodAutoscaler"}
    assert hpas == {"detector", "detector-rig1"}
    claims = {v["persistentVolumeClaim"]["claimName"] for n in ("tracker", "tracker-rig1")
              for v in deployments[n]["spec"]["template"]["spec"]["volumes"]}
    assert claims == {"tracker-state", "tracker-state-rig1"}  # each rig's id ledger its own
