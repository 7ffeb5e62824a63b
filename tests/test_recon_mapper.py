"""``recon.mapper``: which mapper runs, and when ``auto`` falls back from the global mapper
to the incremental one (the mappers themselves replaced by stand-ins; the real ones run in
test_recon, test_recon_models and test_dense)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from avr_mission.config import config_from_dict
from avr_mission.errors import ConfigError
from avr_mission.recon import sfm


class _Model:
    def __init__(self, n: int) -> None:
        self.n = n

    def num_reg_images(self) -> int:
        return self.n


def _run(
    monkeypatch: pytest.MonkeyPatch,
    mapper: str,
    global_sizes: list[int],
    n_photos: int = 100,
    incremental_size: int | None = None,
    misfit: str = "",
) -> tuple[dict, list[str]]:
    ran: list[str] = []

    def fake_global(*args: object) -> dict:
        ran.append("global")
        return {k: _Model(n) for k, n in enumerate(global_sizes)}

    def fake_incremental(*args: object) -> dict:
        ran.append("incremental")
        return {0: _Model(n_photos if incremental_size is None else incremental_size)}

    monkeypatch.setattr(sfm, "global_models", fake_global)
    monkeypatch.setattr(sfm, "incremental_models", fake_incremental)
    monkeypatch.setattr(sfm, "global_misfit", lambda *args: misfit)
    rc = dataclasses.replace(config_from_dict({}, source="<t>").recon, mapper=mapper)
    priors = {f"v/IMG_{k:05d}.jpg": np.zeros(3) for k in range(n_photos)}
    models, info = sfm.run_mapper(Path("db"), Path("img"), priors, Path("work"), rc)
    assert len(models) == (len(global_sizes) if info["mapper"] == "global" else 1)
    return info, ran


def test_auto_keeps_the_global_model_when_it_registers_enough(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    info, ran = _run(monkeypatch, "auto", [95])
    assert ran == ["global"] and info["why"] == "" and info["global_registered"] == 95
    assert info["incremental_registered"] is None and set(info["times_s"]) == {"global"}


@pytest.mark.parametrize(
    ("sizes", "why"), [([94], "registered 94 of 100"), ([80, 20], "made 2 models")]
)
def test_auto_falls_back_to_the_incremental_mapper(
    monkeypatch: pytest.MonkeyPatch, sizes: list[int], why: str
) -> None:
    info, ran = _run(monkeypatch, "auto", sizes)
    assert ran == ["global", "incremental"] and why in info["why"]
    assert info["mapper"] == "incremental"
    assert info["global_registered"] == sizes[0] and info["incremental_registered"] == 100
    assert info["global_models"] == len(sizes) and info["incremental_models"] == 1


def test_auto_keeps_the_global_model_where_the_incremental_mapper_does_worse(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # the demo's visit 2 (183 / 191 photos incrementally): neither mapper reaches the share,
    # and the one whose largest model holds more photos is kept
    info, ran = _run(monkeypatch, "auto", [90], incremental_size=85)
    assert ran == ["global", "incremental"] and info["mapper"] == "global"
    assert (
        "registered 90 of 100" in info["why"]
        and "incremental mapper's largest holds 85" in (info["why"])
    )
    info, ran = _run(monkeypatch, "auto", [60, 30], incremental_size=60)
    assert info["mapper"] == "incremental"  # a tie: one model is kept over two


def test_auto_falls_back_where_the_global_model_is_off_its_logged_positions(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # ours on the benchmark's village: GLOMAP put 128 / 152 photos in one model with 20 of
    # them tens of metres off; the incremental mapper's fewer photos are kept all the same
    off = "off its logged positions: 108 of 128 cameras within recon.align_max_error_m"
    info, ran = _run(monkeypatch, "auto", [98], incremental_size=80, misfit=off)
    assert ran == ["global", "incremental"] and info["mapper"] == "incremental"
    assert info["global_misfit"] == off and info["why"] == f"the global mapper's model is {off}"
    info, ran = _run(monkeypatch, "auto", [98], misfit="")
    assert ran == ["global"] and info["global_misfit"] == ""
    # too few photos in the global model, yet more than the incremental mapper's: a global
    # model off its positions is not kept for its size (as it was on the village)
    info, ran = _run(monkeypatch, "auto", [84], incremental_size=54, misfit=off)
    assert info["mapper"] == "incremental" and f"(54), is {off}" in info["why"]


def test_an_explicit_mapper_runs_alone(monkeypatch: pytest.MonkeyPatch) -> None:
    info, ran = _run(monkeypatch, "global", [50, 20])
    assert ran == ["global"] and info["why"] == ""
    info, ran = _run(monkeypatch, "incremental", [95])
    assert ran == ["incremental"] and info["global_registered"] is None


def test_the_mapper_settings_are_checked() -> None:
    with pytest.raises(ConfigError, match=r"recon\.global_min_registered_share"):
        config_from_dict({"recon": {"global_min_registered_share": 0.0}}, source="<t>")
    with pytest.raises(ConfigError, match="mapper"):
        config_from_dict({"recon": {"mapper": "hierarchical"}}, source="<t>")
