"""REST's answers (server/api_client.py calls the server) as OPC UA status codes."""

from __future__ import annotations

from asyncua import ua

#: REST's answers as OPC UA status codes
STATUS = {401: ua.StatusCodes.BadUserAccessDenied, 403: ua.StatusCodes.BadUserAccessDenied,
          404: ua.StatusCodes.BadNotFound, 409: ua.StatusCodes.BadInvalidState,
          422: ua.StatusCodes.BadInvalidArgument, 429: ua.StatusCodes.BadTooManyOperations}
