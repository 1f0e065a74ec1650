"""The downstream campaign (issue 13): recovery datasets → matched manifests → V1–V4 policies → evaluations."""
