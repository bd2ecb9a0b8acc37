"""HTTP plumbing of the service, the same for every resource: ASGI helpers and middlewares (request ids, the route
guard, the body limit, idempotency keys), the error body, strict JSON, uploads and their multipart pre-check,
caching headers, work offloaded to processes, and the OpenAPI document's additions."""
