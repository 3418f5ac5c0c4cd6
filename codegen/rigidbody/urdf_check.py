"""What a URDF must satisfy before safegen derives a controller from it, each failure one clear message.

:func:`check_urdf` reads the XML itself (before Pinocchio, whose parser accepts some of these silently or
fails with a message about its own internals) and refuses, naming the element and what to change:

* a file that is not well-formed XML, or has no ``<robot>`` root;
* a floating or planar base (a ``floating``/``planar`` joint): the methods are for fixed-base arms;
* a closed chain: a link that is the child of two joints, or a joint whose parent or child is no link;
* mimic joints (a ``<mimic>`` couples joints the controller would command independently);
* a link moved by a joint with no mass anywhere below it, a negative mass, a massless link with inertia,
  or an inertia tensor that is not positive semi-definite or violates the triangle inequality
  (``I1 + I2 >= I3`` of the principal moments: no rigid body has it); zero moments (a point mass, a thin
  rod) are allowed where the mass matrix stays positive definite (:func:`check_mass_matrix`);
* with ``need_limits``: a revolute or prismatic joint without finite position limits (the safety sets
  are derived from them), a moving joint without a velocity limit (the plausible measurement range is).
  A continuous joint has no limits by definition: ``safegen new`` declares a range for it to edit;
* no moving joint at all.

Locked joints (``lock``) are exempt from the joint rules: they become fixed.
"""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Iterable

import numpy as np

from ..errors import DeclarationError

#: joint types that move (and that safegen can control)
MOVING = ("revolute", "prismatic", "continuous")
#: relative tolerance of the inertia checks (URDF values are printed with few digits)
INERTIA_RTOL = 1e-9


def _inertia(link: ET.Element) -> tuple[float, np.ndarray] | None:
    inertial = link.find("inertial")
    if inertial is None:
        return None
    mass_el, inertia_el = inertial.find("mass"), inertial.find("inertia")
    name = link.get("name")
    try:
        mass = float(mass_el.get("value")) if mass_el is not None else 0.0
        keys = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
        v = {k: float(inertia_el.get(k, 0.0)) for k in keys} if inertia_el is not None else dict.fromkeys(keys, 0.0)
    except (TypeError, ValueError):
        raise DeclarationError(f"link {name!r}: <mass> or <inertia> has a value that is not a number") from None
    if not all(math.isfinite(x) for x in (mass, *v.values())):
        raise DeclarationError(f"link {name!r}: non-finite mass or inertia")
    I = np.array([[v["ixx"], v["ixy"], v["ixz"]], [v["ixy"], v["iyy"], v["iyz"]], [v["ixz"], v["iyz"], v["izz"]]])
    return mass, I


def _check_link_inertia(name: str, mass: float, I: np.ndarray) -> None:
    if mass < 0 or (mass == 0 and np.any(I != 0)):
        raise DeclarationError(f"link {name!r}: mass {mass:g} kg; a body's mass must be positive (or the link "
                               "massless with no inertia)")
    if mass == 0:
        return
    eig = np.linalg.eigvalsh(I)
    scale = max(float(np.abs(eig).max()), 1e-300)
    if eig[0] < -INERTIA_RTOL * scale:
        raise DeclarationError(f"link {name!r}: the inertia tensor is not positive semi-definite (eigenvalues "
                               f"{np.round(eig, 12).tolist()} kg m^2); correct <inertia> (a CAD export in the wrong "
                               "units or about the wrong point is a common cause)")
    a, b, c = eig
    if a + b < c * (1 - INERTIA_RTOL):
        raise DeclarationError(f"link {name!r}: the principal moments {np.round(eig, 12).tolist()} kg m^2 violate "
                               "the triangle inequality I1 + I2 >= I3; no rigid body has this inertia")


def check_urdf(path, lock: Iterable[str] = (), need_limits: bool = True) -> None:
    """Refuse a URDF the methods cannot use (module docstring); returns None when it is fine."""
    path = Path(path)
    where = path.name
    try:
        root = ET.parse(path).getroot()
    except FileNotFoundError:
        raise DeclarationError(f"URDF file not found: {path}") from None
    except ET.ParseError as exc:
        raise DeclarationError(f"{where} is not well-formed XML: {exc}") from None
    if root.tag != "robot":
        raise DeclarationError(f"{where}: the root element is <{root.tag}>, not <robot>")
    lock = set(lock)
    links = {ln.get("name"): ln for ln in root.findall("link")}
    joints = root.findall("joint")
    unknown_lock = lock - {j.get("name") for j in joints}
    if unknown_lock:
        raise DeclarationError(f"{where}: --lock names no joint of the URDF: {sorted(unknown_lock)}")
    parent_of: dict[str, str] = {}
    children: dict[str, list[tuple[str, ET.Element]]] = {}
    for j in joints:
        name, kind = j.get("name"), j.get("type")
        parent = (j.find("parent").get("link") if j.find("parent") is not None else None)
        child = (j.find("child").get("link") if j.find("child") is not None else None)
        if kind in ("floating", "planar"):
            raise DeclarationError(f"{where}: joint {name!r} is {kind}: a floating or planar base is not supported "
                                   "(the methods are for fixed-base arms); fix the base link to the world")
        if parent not in links or child not in links:
            raise DeclarationError(f"{where}: joint {name!r} connects {parent!r} to {child!r}, which are not both "
                                   "links of the file")
        if child in parent_of:
            raise DeclarationError(f"{where}: link {child!r} is the child of joints {parent_of[child]!r} and {name!r}: "
                                   "a closed kinematic chain, which the methods do not support")
        parent_of[child] = name
        children.setdefault(parent, []).append((child, j))
        if j.find("mimic") is not None and name not in lock:
            raise DeclarationError(f"{where}: joint {name!r} mimics {j.find('mimic').get('joint')!r}: mimic joints "
                                   "are not supported; lock it (--lock) or remove the <mimic>")
        if kind in MOVING and name not in lock and need_limits:
            lim = j.find("limit")
            lo = hi = vel = None
            if lim is not None:
                try:
                    lo, hi = float(lim.get("lower", "nan")), float(lim.get("upper", "nan"))
                    vel = float(lim.get("velocity", "nan"))
                except ValueError:
                    raise DeclarationError(f"{where}: joint {name!r}: <limit> has a value that is not a number") \
                        from None
            if kind != "continuous" and (lo is None or not (math.isfinite(lo) and math.isfinite(hi) and lo < hi)):
                raise DeclarationError(f"{where}: joint {name!r} has no finite position limits (lower < upper): the "
                                       "safety set is derived from them; add <limit lower=... upper=...> or lock it")
            if vel is None or not (math.isfinite(vel) and vel > 0):
                raise DeclarationError(f"{where}: joint {name!r} has no positive velocity limit: the plausible "
                                       "measurement range is derived from it; add <limit velocity=...>")
    if not any(j.get("type") in MOVING and j.get("name") not in lock for j in joints):
        raise DeclarationError(f"{where}: no joint moves (revolute, prismatic or continuous, not locked): nothing "
                               "to control")
    roots = [ln for ln in links if ln not in parent_of]
    if len(roots) != 1:
        raise DeclarationError(f"{where}: {len(roots)} root links ({sorted(roots)[:4]}); a URDF is one tree")
    masses = {}
    for name, ln in links.items():
        inert = _inertia(ln)
        mass = 0.0
        if inert is not None:
            _check_link_inertia(name, *inert)
            mass = inert[0]
        masses[name] = mass

    def subtree_mass(link: str) -> float:
        return masses[link] + sum(subtree_mass(c) for c, _ in children.get(link, ()))

    for j in joints:
        if j.get("type") in MOVING and j.get("name") not in lock:
            child = j.find("child").get("link")
            if subtree_mass(child) <= 0:
                raise DeclarationError(f"{where}: joint {j.get('name')!r} moves link {child!r}, but no link from "
                                       "there on has an <inertial> with mass: the mass matrix would be singular")


#: configurations at which the mass matrix is checked
MASS_MATRIX_SAMPLES = 50
#: the mass matrix counts as singular below this fraction of its largest eigenvalue
MASS_MATRIX_RCOND = 1e-10


def check_mass_matrix(model, name: str = "the robot", samples: int = MASS_MATRIX_SAMPLES, seed: int = 0) -> float:
    """The joint-space mass matrix M(q) of a Pinocchio ``model`` is positive definite at ``samples`` random
    configurations within the limits; returns the smallest eigenvalue seen, or refuses naming the joint
    whose direction has (almost) no inertia."""
    from . import robots

    data = model.createData()
    rng = np.random.default_rng(seed)
    worst = math.inf
    for q in robots.random_configuration(model, rng, samples):
        lam, vec = np.linalg.eigh(robots.mass_matrix(model, data, q))
        if lam[0] <= MASS_MATRIX_RCOND * max(lam[-1], 1e-300):
            joint = model.names[1 + int(np.argmax(np.abs(vec[:, 0])))]
            raise DeclarationError(f"{name}: the mass matrix is singular (smallest eigenvalue {lam[0]:.3g}) at q = "
                                   f"{np.round(q, 3).tolist()}: nothing has inertia about joint {joint!r}'s motion; "
                                   "give the links it moves an <inertial> with a positive-definite inertia")
        worst = min(worst, float(lam[0]))
    return worst
