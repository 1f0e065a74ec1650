"""Kintsugi simulation layer: MuJoCo Franka cube lift-and-transport, snapshots, experts, branching."""
