"""Plain torch building blocks of the learned policies (no RLlib imports)."""
