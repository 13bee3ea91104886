// Decode an MCAP file with the TypeScript @mcap/core reader, independently of the Python stack.
//
//   node tests/js/decode_mcap.mjs FILE.mcap [TOPIC...]
//
// Prints one JSON object per line: first {"kind":"summary", ...} (profile, library, channels,
// message counts, attachments, metadata), then {"kind":"message", topic, schema, encoding,
// logTime, publishTime, message} in log-time order for the given topics (all topics if none).
// Protobuf messages are decoded with protobufjs from the FileDescriptorSet stored in the MCAP
// schema record; JSON messages are parsed. Byte fields are summarised as
// {"$bytes": length, "head": first 16 bytes hex, "sha256": hex} so images stay small.
import { createHash } from "node:crypto";
import { open } from "node:fs/promises";
import { createRequire } from "node:module";

import { McapIndexedReader } from "@mcap/core";
import { decompress as zstdDecompress } from "fzstd";

const require = createRequire(import.meta.url);
const protobuf = require("protobufjs");
const descriptor = require("protobufjs/ext/descriptor");

class FileReadable {
  constructor(handle, size) {
    this.handle = handle;
    this.fileSize = size;
  }
  async size() {
    return BigInt(this.fileSize);
  }
  async read(offset, length) {
    const buffer = new Uint8Array(Number(length));
    const { bytesRead } = await this.handle.read(buffer, 0, Number(length), Number(offset));
    if (bytesRead !== Number(length)) throw new Error(`short read at ${offset}: ${bytesRead} of ${length}`);
    return buffer;
  }
}

const decompressHandlers = {
  zstd: (data, size) => {
    const out = zstdDecompress(data, new Uint8Array(Number(size)));
    if (out.length !== Number(size)) throw new Error(`zstd chunk decompressed to ${out.length}, not ${size} bytes`);
    return out;
  },
};

function summariseBytes(bytes) {
  const buf = Buffer.from(bytes.buffer, bytes.byteOffset, bytes.byteLength);
  return { $bytes: buf.length, head: buf.subarray(0, 16).toString("hex"), sha256: createHash("sha256").update(buf).digest("hex") };
}

function plain(value) {
  if (value instanceof Uint8Array) return summariseBytes(value);
  if (typeof value === "bigint") return value.toString();
  if (Array.isArray(value)) return value.map(plain);
  if (value && typeof value === "object") {
    if (typeof value.toNumber === "function" && "low" in value && "high" in value) return value.toString();
    return Object.fromEntries(Object.entries(value).map(([k, v]) => [k, plain(v)]));
  }
  return value;
}

function makeDecoder(schema, encoding) {
  if (encoding === "protobuf") {
    if (schema.encoding !== "protobuf") throw new Error(`schema ${schema.name} has encoding ${schema.encoding}`);
    const fds = descriptor.FileDescriptorSet.decode(schema.data);
    const root = protobuf.Root.fromDescriptor(fds);
    const type = root.lookupType(schema.name);
    return (data) => type.toObject(type.decode(data), { longs: String, enums: String, defaults: true, bytes: Uint8Array });
  }
  if (encoding === "json") {
    const text = new TextDecoder();
    return (data) => JSON.parse(text.decode(data));
  }
  throw new Error(`no decoder for message encoding ${encoding}`);
}

async function main() {
  const [file, ...topics] = process.argv.slice(2);
  if (!file) {
    console.error("usage: node decode_mcap.mjs FILE.mcap [TOPIC...]");
    process.exit(2);
  }
  const handle = await open(file, "r");
  try {
    const { size } = await handle.stat();
    const reader = await McapIndexedReader.Initialize({ readable: new FileReadable(handle, size), decompressHandlers });
    const channels = [...reader.channelsById.values()];
    const counts = reader.statistics ? Object.fromEntries([...reader.statistics.channelMessageCounts].map(
      ([id, n]) => [reader.channelsById.get(id)?.topic ?? String(id), n.toString()])) : {};
    const attachments = [];
    for await (const a of reader.readAttachments()) attachments.push({ name: a.name, mediaType: a.mediaType, bytes: a.data.length });
    const metadata = {};
    for await (const m of reader.readMetadata()) metadata[m.name] = Object.fromEntries(m.metadata);
    console.log(JSON.stringify({
      kind: "summary", profile: reader.header.profile, library: reader.header.library,
      channels: channels.map((c) => ({ topic: c.topic, schema: reader.schemasById.get(c.schemaId)?.name ?? "", encoding: c.messageEncoding })),
      counts, attachments, metadata, chunks: reader.chunkIndexes.length,
    }));
    const decoders = new Map();
    const wanted = topics.length > 0 ? topics : undefined;
    for await (const msg of reader.readMessages({ topics: wanted })) {
      const channel = reader.channelsById.get(msg.channelId);
      const schema = reader.schemasById.get(channel.schemaId);
      if (!decoders.has(channel.id)) decoders.set(channel.id, makeDecoder(schema, channel.messageEncoding));
      console.log(JSON.stringify({
        kind: "message", topic: channel.topic, schema: schema.name, encoding: channel.messageEncoding,
        logTime: msg.logTime.toString(), publishTime: msg.publishTime.toString(),
        message: plain(decoders.get(channel.id)(msg.data)),
      }));
    }
  } finally {
    await handle.close();
  }
}

main().catch((err) => {
  console.error(`decode_mcap: ${err.stack ?? err}`);
  process.exit(1);
});
