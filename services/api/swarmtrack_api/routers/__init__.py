"""HTTP and WebSocket routes of the API, one module per resource."""
