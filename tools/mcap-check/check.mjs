// An independent reader of an MCAP file: the MCAP project's TypeScript library (the one
// Foxglove is built on, with Foxglove's zstd) reads it twice, record by record as a stream (every chunk's CRC,
// the data section's and the summary's) and through its index; every message is decoded
// with Foxglove's own ROS 2 message-definition parser and CDR deserializer. Prints JSON:
// the profile, per topic its schema, encoding, count and first and last messages decoded,
// and every problem found (exit 1 if any).
//
//     node tools/mcap-check/check.mjs FILE.mcap
import { readFile } from "node:fs/promises";

import { McapIndexedReader, McapStreamReader } from "@mcap/core";
import { parse } from "@foxglove/rosmsg";
import { MessageReader } from "@foxglove/rosmsg2-serialization";
import zstd from "@foxglove/wasm-zstd";

await zstd.isLoaded;
// the chunks' compression, as Foxglove decompresses them
const decompressHandlers = { zstd: (buffer, size) => zstd.decompress(buffer, Number(size)) };

const path = process.argv[2];
const bytes = new Uint8Array(await readFile(path));
const problems = [];

// 1. as a stream: every record, with its CRCs checked
const stream = new McapStreamReader({ validateCrcs: true, decompressHandlers });
stream.append(bytes);
const schemas = new Map();
const channels = new Map();
const readers = new Map();
const topics = {};
let header = null;
let records = 0;
let done = false;
for (;;) {
  let record;
  try {
    record = stream.nextRecord();
  } catch (err) {
    problems.push(`stream: ${err.message}`);
    break;
  }
  if (record === undefined) {
    break;
  }
  records += 1;
  if (record.type === "Header") {
    header = { profile: record.profile, library: record.library };
  } else if (record.type === "Schema") {
    if (!schemas.has(record.id)) {
      schemas.set(record.id, record);
    }
  } else if (record.type === "Channel") {
    if (channels.has(record.id)) {
      continue;                                   // (the summary section repeats them)
    }
    channels.set(record.id, record);
    const schema = schemas.get(record.schemaId);
    topics[record.topic] = { schema: schema?.name, schemaEncoding: schema?.encoding,
                             messageEncoding: record.messageEncoding, count: 0 };
    if (schema?.encoding === "ros2msg" && record.messageEncoding === "cdr") {
      try {
        readers.set(record.id, new MessageReader(parse(new TextDecoder().decode(schema.data), { ros2: true })));
      } catch (err) {
        problems.push(`${record.topic}: its definition does not parse: ${err.message}`);
      }
    } else {
      problems.push(`${record.topic}: not ros2msg/cdr (${schema?.encoding}/${record.messageEncoding})`);
    }
  } else if (record.type === "Message") {
    const channel = channels.get(record.channelId);
    if (channel === undefined) {
      problems.push(`a message on channel ${record.channelId}, which no Channel record declared`);
      continue;
    }
    const t = topics[channel.topic];
    t.count += 1;
    const reader = readers.get(record.channelId);
    if (reader !== undefined) {
      try {
        const decoded = { logTime: record.logTime.toString(), message: reader.readMessage(record.data) };
        if (t.count === 1) {
          t.first = decoded;
        }
        t.last = decoded;
      } catch (err) {
        problems.push(`${channel.topic} message ${t.count}: does not decode: ${err.message}`);
      }
    }
  } else if (record.type === "DataEnd") {
    done = true;
  }
}
if (!done) {
  problems.push("stream: no DataEnd record (the file was cut?)");
}

// 2. through its index: the summary's counts are the stream's
try {
  const indexed = await McapIndexedReader.Initialize({
    decompressHandlers,
    readable: {
      size: async () => BigInt(bytes.length),
      read: async (offset, size) => bytes.slice(Number(offset), Number(offset + size)),
    },
  });
  const byChannel = indexed.statistics?.channelMessageCounts ?? new Map();
  for (const [id, channel] of indexed.channelsById) {
    const want = topics[channel.topic]?.count ?? 0;
    const got = Number(byChannel.get(id) ?? 0n);
    if (got !== want) {
      problems.push(`${channel.topic}: the summary counts ${got} messages, the stream ${want}`);
    }
  }
  let n = 0;
  for await (const _ of indexed.readMessages()) {
    n += 1;
  }
  const total = Object.values(topics).reduce((a, t) => a + t.count, 0);
  if (n !== total) {
    problems.push(`the index reaches ${n} messages, the stream ${total}`);
  }
} catch (err) {
  problems.push(`index: ${err.message}`);
}

const replacer = (_, v) => (typeof v === "bigint" ? v.toString() : v);
process.stdout.write(JSON.stringify({ file: path, header, records, topics, problems }, replacer) + "\n");
process.exit(problems.length ? 1 : 0);
