"""What a peer can make a coordinator take (common/transport.py): messages over their key's cap
are refused on arrival while the coordinator goes on serving, and the admin space tells an
anonymous client nothing, whatever the configuration file says."""

from __future__ import annotations

import json
from pathlib import Path

from bfc.common import protocol, transport
from bfc.common import run_protocol as rp


def test_every_session_caps_messages_and_hides_its_admin_space(tmp_path: Path) -> None:
    generous = tmp_path / "zenoh.json5"
    generous.write_text(json.dumps({
        "adminspace": {"enabled": True, "permissions": {"read": True, "write": True}},
        "transport": {"link": {"rx": {"max_message_size": 2**34}},
                      "shared_memory": {"enabled": True}},
    }))
    for mode in ("peer", "client"):
        config = json.loads(str(transport.session_config(mode, "tcp/127.0.0.1:7447",
                                                         generous)))
        assert config["adminspace"]["enabled"] is False
        assert config["adminspace"]["permissions"] == {"read": False, "write": False}
        assert config["transport"]["link"]["rx"]["max_message_size"] \
            == transport.MAX_MESSAGE_BYTES
        assert config["transport"]["shared_memory"]["enabled"] is False
        limits = {key: rule["size_limit"] for rule in config["low_pass_filter"]
                  for key in rule["key_exprs"]}
        assert limits[protocol.key_result("*")] == transport.MAX_RESULT_BYTES
        assert limits[protocol.key_work("*", "*")] == transport.MAX_REQUEST_BYTES
        assert limits[rp.key_run_lease("*")] == transport.MAX_REQUEST_BYTES
        assert rp.key_run_report("*") not in limits  # under the whole-message cap only
