"""`python -m server.opcua`: the gateway's process (server/opcua/gateway.py)."""

from .gateway import main

main()
