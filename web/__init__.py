"""The operators' dashboard (importable as `server.web`, package data): plain HTML and JS
modules, the pinned browser libraries npm installs in node_modules, and the API's types
generated from its OpenAPI (api.d.ts), against which the tests type-check app.js."""
