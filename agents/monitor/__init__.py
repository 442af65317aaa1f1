"""The monitor: the pure `Auditor` (collisions, area violations, overlaps, stuck couriers), live over Zenoh and on
recordings, the audit report, and reading a factory's reservations."""
