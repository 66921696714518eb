"""Building one episode's PyODE world: bodies, masses, hinges, floor, walls and the contacts.

:func:`build_world` makes the ODE objects of the humanoid (robot.model) standing at rest;
:func:`near_callback` is the Python loop's collision callback that turns touching geom pairs into
contact joints (docs/humanoid-model.md §2, docs/ode-bindings.md).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import ode

from robot.model import Model, Surface

# ODE 0.16's hinge parameter numbers. PyODE's own constants are those of an older ODE (its
# ParamFudgeFactor is 0.16's HiVel): pass the numbers explicitly (docs/ode-bindings.md).
PARAM_LO_STOP = 0
PARAM_HI_STOP = 1
PARAM_FUDGE_FACTOR = 6


# QuickStep reorders constraints with ODE's one process-wide random generator, which PyODE does
# not expose: reseed it at every reset so an episode depends only on its inputs (resumable runs,
# bit-identical repeats). dWorldStep does not use it.
_LIBODE = ctypes.CDLL(ctypes.util.find_library("ode") or "libode.so.8")
_LIBODE.dRandSetSeed.argtypes = [ctypes.c_ulong]
_LIBODE.dRandSetSeed.restype = None
ODE_RAND_SEED = 0


def reseed_ode() -> None:
    """Reset ODE's process-wide random generator to ``ODE_RAND_SEED`` (QuickStep's order)."""
    _LIBODE.dRandSetSeed(ODE_RAND_SEED)


# PyODE frees a World's ODE bodies with the World, and a Body frees its ODE body again without
# checking; Python's cycle collector may free the World first (a simulator held in any reference
# cycle, e.g. by a caught exception's traceback), which crashes. A retired World is therefore
# kept alive until the next world is built, after its Bodies are gone.
_RETIRED_WORLDS: list[ode.World] = []


@dataclass
class World:
    """One episode's ODE objects; rebuilt at every reset so episodes are independent."""

    world: ode.World
    space: ode.SimpleSpace
    group: ode.JointGroup
    bodies: list[ode.Body]
    geoms: list[ode.GeomObject]
    joints: list[ode.HingeJoint]
    floor: ode.GeomPlane
    walls: list[ode.GeomBox] = field(default_factory=list)

    def __del__(self) -> None:
        _RETIRED_WORLDS.append(self.world)


def build_world(m: Model, wall_boxes: tuple[tuple[float, ...], ...]) -> World:
    """The humanoid ``m`` standing at rest in a new ODE world, with a floor and ``wall_boxes``
    (cx, cy, cz, lx, ly, lz, yaw). Category/collide bits let only pairs that may touch reach the
    near callback: links not joined by a hinge, links and floor, links and walls."""
    _RETIRED_WORLDS.clear()
    world = ode.World()
    world.setGravity(m.gravity)
    world.setERP(m.erp)
    world.setCFM(m.cfm)  # before the joints: their stop ERP/CFM copy the world's
    space = ode.SimpleSpace()
    bodies, geoms = [], []
    n = len(m.links)
    floor_bit, wall_bit = 1 << n, 1 << (n + 1)
    joined = m.joined_pairs()
    for k, link in enumerate(m.links):
        body = ode.Body(world)
        mass = ode.Mass()
        if link.shape == "box":
            mass.setBox(1000.0, *link.size)
            geom = ode.GeomBox(space, lengths=link.size)
        elif link.shape == "sphere":
            mass.setSphere(1000.0, link.size[0])
            geom = ode.GeomSphere(space, radius=link.size[0])
        else:
            mass.setCappedCylinder(1000.0, link.mass_axis, link.size[0], link.size[1])
            geom = ode.GeomCapsule(space, radius=link.size[0], length=link.size[1])
        mass.adjust(link.mass)
        body.setMass(mass)
        body.setPosition((link.pos[0], link.pos[1], link.pos[2] + m.base_height))
        body.setQuaternion(link.quat)
        geom.setBody(body)
        # Collide with every link not joined by a hinge, with the floor and the walls.
        collide = floor_bit | wall_bit
        for other in range(n):
            if other != k and frozenset((k, other)) not in joined:
                collide |= 1 << other
        geom.setCategoryBits(1 << k)
        geom.setCollideBits(collide)
        bodies.append(body)
        geoms.append(geom)
    joints = []
    for j in m.joints:
        h = ode.HingeJoint(world)
        h.attach(bodies[j.parent], bodies[j.child])
        h.setAnchor((j.anchor[0], j.anchor[1], j.anchor[2] + m.base_height))
        h.setAxis(j.axis)
        if j.lo is not None:
            h.setParam(PARAM_LO_STOP, j.lo)
            h.setParam(PARAM_HI_STOP, j.hi)
        h.setParam(PARAM_FUDGE_FACTOR, m.fudge_factor)
        joints.append(h)
    floor = ode.GeomPlane(space, (0.0, 0.0, 1.0), 0.0)
    robot_bits = (1 << n) - 1
    floor.setCategoryBits(floor_bit)
    floor.setCollideBits(robot_bits)  # never the walls
    walls = []
    for cx, cy, cz, lx, ly, lz, yaw in wall_boxes:
        w = ode.GeomBox(space, lengths=(lx, ly, lz))
        w.setPosition((cx, cy, cz))
        w.setQuaternion((math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)))
        w.setCategoryBits(wall_bit)
        w.setCollideBits(robot_bits)
        walls.append(w)
    return World(world, space, ode.JointGroup(), bodies, geoms, joints, floor, walls)


def near_callback(
    w: World, s: Surface, counters: list[int]
) -> Callable[[object, ode.GeomObject, ode.GeomObject], None]:
    """The Python loop's near callback: up to ``s.max_contacts`` contact joints per touching
    pair, with the surface's friction, bounce and soft CFM. It adds the contact points to
    ``counters[0]`` and the floor-touching links' bits to ``counters[1]``.

    The callback mutates ``counters``, never the simulator: a closure referring to the
    simulator would make a reference cycle through ODE objects, which PyODE cannot collect
    safely (its JointGroup.__dealloc__ fails after the cycle collector's clear).
    """
    world, group, floor = w.world, w.group, w.floor
    maxc = s.max_contacts
    mode = ode.ContactBounce | ode.ContactSoftCFM
    mu, bounce, bounce_vel, soft_cfm = s.mu, s.bounce, s.bounce_vel, s.soft_cfm
    if math.isinf(mu):
        mu = ode.Infinity
    collide, contact_joint = ode.collide, ode.ContactJoint
    bit_of = {g: 1 << k for k, g in enumerate(w.geoms)}

    def near(_: object, g1: ode.GeomObject, g2: ode.GeomObject) -> None:
        contacts = collide(g1, g2)
        if not contacts:
            return
        if len(contacts) > maxc:
            contacts = contacts[:maxc]
        b1, b2 = g1.getBody(), g2.getBody()
        for c in contacts:
            c.setMode(mode)
            c.setMu(mu)
            c.setBounce(bounce)
            c.setBounceVel(bounce_vel)
            c.setSoftCFM(soft_cfm)
            contact_joint(world, group, c).attach(b1, b2)
        counters[0] += len(contacts)
        if g1 is floor:
            counters[1] |= bit_of[g2]
        elif g2 is floor:
            counters[1] |= bit_of[g1]

    return near
