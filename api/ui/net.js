// The page's two ways to the service: JSON over HTTP (/v1 with the bearer token in the Authorization header)
// and /v1/stream (the token as the subprotocol pcw.bearer.<base64url>, beside pcw.v1: docs/api.md).
// The token lives in sessionStorage (this tab only) and never goes in a URL.

const TOKEN_KEY = "pcw-token";

export const token = {
  get: () => sessionStorage.getItem(TOKEN_KEY),
  set: (t) => sessionStorage.setItem(TOKEN_KEY, t),
  clear: () => sessionStorage.removeItem(TOKEN_KEY),
};

export class Unauthorized extends Error {}

/** A service error: its kind, field and message (the JSON error body of docs/api.md). */
export class ServiceError extends Error {
  constructor(body, status) {
    super(body && body.message ? body.message : `HTTP ${status}`);
    this.body = body || {};
    this.status = status;
    this.field = this.body.field || null;
  }
}

function base64url(text) {
  const bytes = new TextEncoder().encode(text);
  let bin = "";
  for (const b of bytes) bin += String.fromCharCode(b);
  return btoa(bin).replace(/\+/g, "-").replace(/\//g, "_").replace(/=+$/, "");
}

/** The subprotocols a stream offers: pcw.v1, and the token's when there is one. */
export function subprotocols(t) {
  return t ? ["pcw.v1", "pcw.bearer." + base64url(t)] : ["pcw.v1"];
}

async function request(method, path, body) {
  const headers = {};
  const t = token.get();
  if (t) headers["Authorization"] = "Bearer " + t;
  if (body !== undefined) headers["Content-Type"] = "application/json";
  const r = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  const data = await r.json().catch(() => null);
  if (r.status === 401) throw new Unauthorized(data && data.message);
  if (!r.ok) throw new ServiceError(data, r.status);
  return data;
}

export const api = {
  get: (path) => request("GET", path),
  post: (path, body) => request("POST", path, body),
};

/**
 * One /v1/stream connection: configure(config) resolves with the ready frame or rejects with a
 * ServiceError (the stream is then closed by the server, and the next configure opens a new one);
 * step(state, wrench) resolves with the answer (an error frame rejects with a ServiceError).
 * Answers come in the order sent, so a FIFO of waiting promises matches them.
 */
export class Stream {
  constructor() {
    this.ws = null;
    this.waiting = [];
    this.nextId = 1;
    this.opening = null;
  }

  _open() {
    if (this.ws && this.ws.readyState <= 1 && this.opening) return this.opening;
    const url = (location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/v1/stream";
    const ws = new WebSocket(url, subprotocols(token.get()));
    this.ws = ws;
    this.opening = new Promise((resolve, reject) => {
      ws.onopen = () => resolve(ws);
      ws.onerror = () => reject(new Error("the stream could not be opened"));
    });
    const waiting = (this.waiting = []);  // this connection's own: a closing one rejects only its own
    ws.onmessage = (ev) => {
      const frame = JSON.parse(ev.data);
      const w = waiting.shift();
      if (frame.error && !("id" in frame) && this.ws === ws) {
        this.ws = null;  // a refused configuration: the server closes this connection next; the next opens anew
        this.opening = null;
      }
      if (!w) return;
      if (frame.error) w.reject(new ServiceError(frame.error, 0));
      else w.resolve(frame);
    };
    ws.onclose = (ev) => {
      if (this.ws === ws) { this.ws = null; this.opening = null; }
      const err = ev.code === 1008 && !ev.reason.startsWith("configuration")
        ? new Unauthorized(ev.reason) : new Error(`stream closed (${ev.code} ${ev.reason})`);
      for (const w of waiting.splice(0)) w.reject(err);
    };
    return this.opening;
  }

  _send(obj) {
    return new Promise((resolve, reject) => {
      this.waiting.push({ resolve, reject });
      this.ws.send(JSON.stringify(obj));
    });
  }

  async configure(config) {
    const fresh = !(this.ws && this.ws.readyState === 1);
    await this._open();
    return this._send(fresh ? config : { config });
  }

  step(state, wrench) {
    if (!this.ws || this.ws.readyState !== 1) return Promise.reject(new Error("the stream is not open"));
    return this._send({ id: this.nextId++, state, wrench });
  }

  close() {
    if (this.ws) this.ws.close(1000, "done");
    this.ws = null;
    this.opening = null;
  }
}
