"""The committed default database (assets/cgdb_models/ycb.zarr) is complete and self-consistent."""

from __future__ import annotations

import numpy as np

from cgdb_mj.database import Database
from cgdb_mj.demo import DEFAULT_DATABASE
from cgdb_mj.descriptors import match, pack_bags


def test_the_default_database_bags_are_its_codebooks_and_each_model_matches_itself():
    db = Database(DEFAULT_DATABASE)
    assert all(db.has(s) for s in ("objects", "views", "codebook", "grasps"))
    codebook = db.codebook()
    assert codebook.descriptor == "rootsift" and abs(codebook.n_words - 1500) <= 75
    bags = db.bags()
    for i in (0, len(db) // 2, len(db) - 1):
        np.testing.assert_array_equal(bags[i], pack_bags(codebook.bags(*db.view_features(i))))
    capsets = db.capsets(np.pi)
    index = db.cap_index(np.pi)
    assert index is db.cap_index(np.pi)  # built once
    for i in range(0, len(db), 7):
        m = match(capsets[i, 11], capsets, k=1)
        assert m.models[0] == i and m.distances[0] == 0.0
        # A single view's bag, as sparse as a sensed Cap: the index finds what the scan finds.
        view = bags[i, 11]
        np.testing.assert_array_equal(index.match(view, 5).models, match(view, capsets, 5).models)
    assert (db.grasp_counts() == 15).all()
