"""Where a push can end and still move something: past an object, on a line through it."""

import numpy as np

from learning.masks.push_lines import through_objects


def _block(r0, r1, c0, c1):
    objects = np.zeros((128, 128), bool)
    objects[r0:r1, c0:c1] = True
    return objects


def test_endpoints_lie_past_the_object_on_lines_through_it():
    objects = _block(60, 73, 60, 73)  # a 13-px block to the right of the fingers at (66, 50)
    ends = through_objects(objects, (66, 50), contact_px=3, beyond_px=4)
    assert ends[66, 64] and ends[66, 127] and ends[60, 100] and ends[72, 100]
    assert not ends[66, 63]  # 3 px into the block: the push would stop on its face
    assert not ends[66, 40] and not ends[30, 66] and not ends[100, 66]  # behind, beside
    assert not ends[66, 50]
    # against brute force: the segment's clearance from the nearest object pixel
    obj = np.argwhere(objects).astype(float)
    start = np.array([66.0, 50.0])
    for e in np.random.default_rng(0).integers(0, 128, size=(400, 2)):
        d = e - start
        t = np.clip((obj - start) @ d / max(d @ d, 1e-9), 0, 1)
        clearance = np.hypot(*(obj - start - t[:, None] * d).T).min()
        reach = np.hypot(*d) - np.hypot(*(obj - start).T).min()
        if clearance <= 2.5 and reach >= 6:
            assert ends[tuple(e)], e
        if clearance >= 4:
            assert not ends[tuple(e)], e


def test_the_nearest_object_on_a_line_decides_where_it_ends():
    ends = through_objects(_block(60, 73, 60, 73) | _block(60, 73, 100, 113), (66, 50))
    assert ends[66, 64] and ends[66, 90]  # past the first block, before and past the second


def test_nothing_to_push_gives_no_endpoint():
    assert not through_objects(np.zeros((128, 128), bool), (66, 50)).any()


def test_the_lines_turn_with_the_scene():
    objects = _block(60, 73, 60, 73) | _block(20, 30, 90, 120)
    ends = through_objects(objects, (66, 50))
    for k in (1, 2, 3):
        r, c = 66, 50
        for _ in range(k):  # np.rot90 by +90 degrees maps (r, c) -> (127 - c, r)
            r, c = 127 - c, r
        assert np.array_equal(through_objects(np.rot90(objects, k), (r, c)), np.rot90(ends, k))


def test_a_capped_push_ends_at_most_that_far_past_the_object_s_near_face():
    objects = _block(60, 73, 60, 73)  # the near face is 10 px from the fingers at (66, 50)
    free = through_objects(objects, (66, 50))
    capped = through_objects(objects, (66, 50), max_px=20)
    assert capped[66, 64] and capped[66, 80] and not capped[66, 81] and free[66, 81]
    assert not (capped & ~free).any()  # the cap only takes endpoints away
    rows, cols = np.mgrid[:128, :128]
    dist = np.hypot(rows - 66, cols - 50)
    assert dist[capped].max() <= 10 + 20 + 3  # the near face along a slanted line is farther
    # the core lines (inside_px) are capped from the object's own near face too
    core = through_objects(objects, (66, 50), inside_px=3, max_px=20)
    assert core[66, 80] and not core[66, 81] and not (core & ~capped).any()


def test_centre_lines_pass_within_contact_of_an_object_s_centre_not_by_its_end():
    objects = _block(60, 71, 40, 72)  # 11 x 32 px, long axis along the columns, centre (65, 56)
    centre = np.zeros_like(objects)
    centre[65, 56] = True
    start = (50, 56)  # the fingers beside its long side
    ends = through_objects(objects, start, cores=centre)
    core = through_objects(objects, start, inside_px=3)
    assert ends[80, 56] and ends[80, 52] and ends[80, 60]  # 0-2 px from the centre at row 65
    assert core[80, 46] and not ends[80, 46]  # 5 px off: it meets the block towards one end
    assert core[80, 42] and not ends[80, 42]
    assert not (ends & ~core).any()  # the centre lines are among the core lines here
    rows, cols = np.nonzero(ends)
    off = np.abs((cols - 56) * (65 - 50) / (rows - 50))  # where each line crosses row 65
    assert off.max() <= 3 + 1  # contact_px, and one 2-degree bin
    assert np.array_equal(
        through_objects(objects, start, cores=np.zeros_like(objects)),
        through_objects(objects, start),
    )  # no centre: the objects as they are
