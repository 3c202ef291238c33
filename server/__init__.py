"""armtwin's HTTP layer: FastAPI routes for operators and MES/PLC gateways, WebSocket
telemetry, bearer tokens with roles and the exclusive control lease. It imports `twin`;
`twin` never imports it."""
