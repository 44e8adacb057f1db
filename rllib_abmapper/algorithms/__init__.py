"""RLlib algorithms of the plugin."""
