"""The project's own synthetic navigation world: procedural layouts, a vectorised ray caster, robot paths."""
