/**
 * Server-sent events from /api/events or /api/runs/{id}/events, parsed into {@link ServerEvent}s.
 *
 * The browser's EventSource reconnects by itself and sends Last-Event-ID, so the server resumes the
 * stream where it broke; the header's connection indicator shows when it is down.
 */

import type { ServerEvent } from "./types";

/**
 * Event kinds the server emits (server/models.py Event.kind); `ready` comes once per connection after
 * any replayed backlog: a page loads its data on `ready` so nothing falls between load and stream.
 */
export const EVENT_KINDS = ["ready", "status", "progress", "metrics", "episode", "artifact", "created", "deleted", "message"];

export type Listener = (ev: ServerEvent) => void;

const conn = () => document.getElementById("conn");

export function parseEvent(kind: string, id: string, raw: string): ServerEvent | null {
  try {
    const data = JSON.parse(raw);
    if (data === null || typeof data !== "object") return null;
    return { id, kind: (data.kind as string) ?? kind, data };
  } catch {
    return null;
  }
}

/** Open a stream; returns a function that closes it. */
export function subscribe(url: string, onEvent: Listener): () => void {
  const es = new EventSource(url);
  const handle = (kind: string) => (e: MessageEvent) => {
    const ev = parseEvent(kind, e.lastEventId, e.data);
    if (ev) onEvent(ev);
  };
  for (const k of EVENT_KINDS) es.addEventListener(k, handle(k) as EventListener);
  es.onopen = () => {
    const c = conn();
    if (c) {
      c.textContent = "live";
      c.className = "conn ok";
    }
  };
  es.onerror = () => {
    const c = conn();
    if (c) {
      c.textContent = es.readyState === EventSource.CLOSED ? "disconnected" : "reconnecting…";
      c.className = "conn bad";
    }
  };
  return () => es.close();
}
