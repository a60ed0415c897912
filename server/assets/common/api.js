// What the server's pages share: one JSON call to the server's API with the signed-in key.
// The key goes only into the `Authorization: Bearer` header (never into a URL, never a cookie);
// a failure is a `StaggerApi.ApiError` with the HTTP status and the error body's code and message
// (status 0: the server did not answer).
"use strict";

(function () {
  class ApiError extends Error {
    constructor(status, code, message) {
      super(message);
      this.status = status;
      this.code = code;
    }
  }

  // GET `path`, or POST `body` as JSON when one is given; resolves to the parsed JSON answer.
  async function request(key, path, body) {
    const headers = { Authorization: "Bearer " + key, Accept: "application/json" };
    if (body !== undefined) headers["Content-Type"] = "application/json";
    let response;
    try {
      response = await fetch(path, {
        method: body === undefined ? "GET" : "POST",
        headers: headers,
        body: body === undefined ? undefined : JSON.stringify(body),
        cache: "no-store",
        credentials: "omit",
        referrerPolicy: "no-referrer",
      });
    } catch (e) {
      throw new ApiError(0, "unreachable", "the server does not answer (" + e.message + ")");
    }
    const text = await response.text();
    let parsed = null;
    try {
      parsed = text ? JSON.parse(text) : null;
    } catch (_) {
      parsed = null;
    }
    if (!response.ok) {
      const err = parsed && parsed.error ? parsed.error : {};
      throw new ApiError(response.status, err.code || "http_" + response.status,
        err.message || text || response.statusText);
    }
    return parsed;
  }

  window.StaggerApi = { ApiError: ApiError, request: request };
})();
