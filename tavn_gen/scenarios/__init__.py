"""Built-in flight scenarios (YAML); load them with :func:`tavn_gen.scenario.load_scenario`."""
