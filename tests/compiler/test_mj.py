"""MuJoCo's warnings go to the logger (stderr), not to a MUJOCO_LOG.TXT in the working folder."""

from __future__ import annotations

import logging

from modarm_jax.compiler.mj import LOGGER, mujoco


def test_mujoco_warning_is_logged_and_writes_no_file(tmp_path, monkeypatch, caplog):
    monkeypatch.chdir(tmp_path)
    xml = '<mujoco><worldbody><body pos="nan 0 0"><geom size="0.1"/></body></worldbody></mujoco>'
    with caplog.at_level(logging.WARNING, logger=LOGGER.name):
        mujoco.MjModel.from_xml_string(xml)  # MuJoCo warns: "XML contains a 'NaN'"
    assert any("NaN" in r.getMessage() for r in caplog.records if r.name == LOGGER.name)
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
