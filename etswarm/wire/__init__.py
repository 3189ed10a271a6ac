"""What travels between processes: the message schema, fixed-width layouts, inbox checks, keys, identities, access rules, and the Zenoh transport."""
