"""Evaluation backends that live beside vitaceval, each in its own worker environment.

A backend names the Python it needs, what to install (pinned by a constraints file that
ships in the package, ``app/envs/constraints/<name>.txt``) and the module that proves the
install works. lerobot 0.6 wants Python >= 3.12 and torch < 2.12; vitaceval runs on 3.11
with torch 2.13, so lerobot cannot be one of its dependencies.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from app.core.storage import sha256_file

CONSTRAINTS_DIR = Path(__file__).resolve().parent / "constraints"


@dataclass(frozen=True)
class Extra:
    """An opt-in addition to an environment (``env create NAME --extra E``): what it installs,
    pinned by ``<backend>-extras.txt`` on top of the backend's pins, and the policies that need it."""

    name: str
    requirements: tuple[str, ...]
    policies: tuple[str, ...]  # policy types (config.json "type") that cannot load without it
    probe: str  # a module that imports once it is installed


@dataclass(frozen=True)
class Backend:
    """One kind of worker environment."""

    name: str
    python: tuple[int, int]  # the oldest minor version that works
    requirements: tuple[str, ...]
    probe: str  # a module the runner must be able to import
    extras: tuple[Extra, ...] = ()

    @property
    def constraints(self) -> Path:
        """The shipped constraints file that pins every package of the environment."""
        return CONSTRAINTS_DIR / f"{self.name}.txt"

    def constraints_sha256(self) -> str:
        """The constraints file's hash, recorded in each environment built from it."""
        return sha256_file(self.constraints)

    @property
    def extras_constraints(self) -> Path:
        """The shipped pins of the extras (layered on ``constraints``, never changing them)."""
        return CONSTRAINTS_DIR / f"{self.name}-extras.txt"

    def extra(self, name: str) -> Extra:
        """The extra called ``name``, or a ValueError listing this backend's extras."""
        for extra in self.extras:
            if extra.name == name:
                return extra
        known = ", ".join(e.name for e in self.extras) or "none"
        raise ValueError(f"the {self.name} environment has no extra {name!r}; its extras: {known}")

    def extra_for(self, policy_type: str) -> Extra | None:
        """The extra a policy type needs, if any."""
        return next((e for e in self.extras if policy_type in e.policies), None)

    @property
    def python_label(self) -> str:
        """``3.12``."""
        return f"{self.python[0]}.{self.python[1]}"


BACKENDS: dict[str, Backend] = {
    "lerobot": Backend(
        name="lerobot",
        python=(3, 12),
        # dataset: LeRobotDataset; diffusion: diffusers; accelerate-dep: what lerobot-train needs.
        requirements=("torch", "torchvision", "lerobot[dataset,diffusion,accelerate-dep]"),
        probe="lerobot.policies.factory",
        # lerobot's own extras: pi (transformers, scipy) for the π0 family, smolvla (transformers,
        # num2words); their weights come with the policy folder, never from a hub.
        extras=(Extra("pi", ("lerobot[pi]",), ("pi0", "pi05", "pi0_fast"),
                      "lerobot.policies.pi0.modeling_pi0"),
                Extra("smolvla", ("lerobot[smolvla]",), ("smolvla",),
                      "lerobot.policies.smolvla.modeling_smolvla")),
    ),
}


def backend(name: str) -> Backend:
    """The backend called ``name``, or a ValueError listing the known ones."""
    try:
        return BACKENDS[name]
    except KeyError:
        raise ValueError(f"unknown worker environment {name!r}; known: {', '.join(BACKENDS)}") from None
