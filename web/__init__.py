"""The operators' dashboard (importable as `server.web`, package data): plain HTML and JS
modules, and the pinned browser libraries npm installs in node_modules."""
