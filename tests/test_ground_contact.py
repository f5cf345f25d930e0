"""Ground contact in the touchdown zone (gcs.supervisor.contact)."""
import numpy as np

from gcs.supervisor.contact import CONTACT_S, GroundContact

TICK = 0.02


def run(contact: GroundContact, t0: float, seconds: float, in_zone: bool, vz: float) -> tuple[float, bool]:
    t, seen = t0, False
    while t < t0 + seconds:
        seen = bool(contact.update(t, np.array([in_zone]), np.array([vz]), np.array([0.1 + t]))[0])
        t += TICK
    return t, seen


def test_a_uav_that_descends_then_stops_is_resting_after_contact_s():
    contact = GroundContact(1)
    t, resting = run(contact, 0.0, 1.0, True, -0.7)
    assert not resting
    t, resting = run(contact, t, CONTACT_S - 2 * TICK, True, 0.0)
    assert not resting
    _, resting = run(contact, t, 4 * TICK, True, 0.0)
    assert resting


def test_hovering_into_the_zone_is_not_contact():
    """A UAV that enters its zone from a hover (no descent yet) is not resting on anything."""
    contact = GroundContact(1)
    _, resting = run(contact, 0.0, 2.0, True, 0.05)
    assert not resting


def test_leaving_the_zone_forgets_the_contact():
    contact = GroundContact(1)
    t, _ = run(contact, 0.0, 1.0, True, -0.7)
    t, resting = run(contact, t, 1.0, True, 0.0)
    assert resting
    t, resting = run(contact, t, TICK, False, 0.0)
    assert not resting
    _, resting = run(contact, t, 1.0, True, 0.0)
    assert not resting


def test_the_distance_from_the_pad_is_kept_from_the_moment_of_contact():
    contact = GroundContact(1)
    t, _ = run(contact, 0.0, 1.0, True, -0.7)
    t, resting = run(contact, t, 1.0, True, 0.0)
    assert resting
    first = float(contact.distance_at_contact[0])
    run(contact, t, 1.0, True, 0.0)
    assert contact.distance_at_contact[0] == first and first < 0.1 + t
