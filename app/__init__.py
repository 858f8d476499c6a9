"""The PDP Sandbox server: viser scene, HTTP API, sessions."""
