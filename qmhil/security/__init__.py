"""Closed by default: MAVLink signing keys and Zenoh credentials per team (:mod:`qmhil.security.keys`), the
bus's access control per role (:mod:`qmhil.security.acl`), and how processes pick them up from the scenario's
``[security]`` table (:mod:`qmhil.security.setup`). See docs/security.md."""
