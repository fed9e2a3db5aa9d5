"""Bags as rosbag2 writes them: a folder with one MCAP file and metadata.yaml (version 9).

Pure: no rclpy. Messages arrive already serialized (CDR) and are stored as they are, with
"ros2msg" schemas holding the complete message definition (dependencies included, each
after a line of 80 '=' and a line ``MSG: pkg/msg/Type``), read from the .msg files of the
installed interface packages. Files are chunked and zstd-compressed and end with their
summary and indexes. ``flush()`` closes the current chunk: a writer killed without warning
loses only what came after its last flush, and ``recover()`` rewrites what is left as a
complete, indexed bag.
"""

from contextlib import contextmanager
from dataclasses import dataclass, field
import os
from pathlib import Path
import re
import struct
import sys
from typing import BinaryIO, Dict, Iterable, Iterator, List, Optional
import zlib

from mcap.exceptions import McapError
from mcap.reader import make_reader, McapReader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer
from mcap_ros2.decoder import DecoderFactory
import yaml
from zstandard import ZstdError

from wmr_control.errors import RecordingError, WmrError

SEPARATOR = '=' * 80
PRIMITIVES = {'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
              'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'}
RUN_METADATA = 'wmr_control.run'
ROSBAG2_METADATA = 'rosbag2'   # the metadata record rosbag2's MCAP storage writes


def interface_search_paths() -> List[Path]:
    """Share folders to look for .msg files in: AMENT_PREFIX_PATH, then this Python's prefix."""
    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    return [Path(prefix) / 'share' for prefix in prefixes]


def _msg_file(type_name: str, search_paths: Iterable[Path]) -> Path:
    package, _, name = type_name.split('/')
    for share in search_paths:
        candidate = share / package / 'msg' / f'{name}.msg'
        if candidate.is_file():
            return candidate
    raise RecordingError(f'no definition of {type_name} (looked for {package}/msg/{name}.msg '
                         'under the share folders of AMENT_PREFIX_PATH)')


def _field_types(text: str, package: str) -> List[str]:
    """Full names (pkg/msg/Type) of the non-primitive field types of a .msg text."""
    types = []
    for raw in text.splitlines():
        line = raw.split('#', 1)[0].strip()
        if not line:
            continue
        if '=' in line.split(None, 1)[-1].replace('<=', ''):
            continue  # a constant: "type NAME=value"
        base = re.sub(r'\[.*\]$', '', line.split()[0])
        base = re.sub(r'<=\d+', '', base)  # bounded strings: string<=10
        if base in PRIMITIVES:
            continue
        if base == 'Header':
            types.append('std_msgs/msg/Header')
        elif '/' in base:
            pkg, name = base.split('/')[0], base.split('/')[-1]
            types.append(f'{pkg}/msg/{name}')
        else:
            types.append(f'{package}/msg/{base}')
    return types


def ros2msg_definition(type_name: str, search_paths: Optional[Iterable[Path]] = None,
                       text: Optional[str] = None) -> str:
    """Give the complete ros2msg definition of ``type_name`` (e.g. nav_msgs/msg/Odometry).

    ``text``: the type's own .msg text, for a type whose package is not installed (its
    dependencies must be).
    """
    paths = list(interface_search_paths() if search_paths is None else search_paths)
    top = _msg_file(type_name, paths).read_text(encoding='utf-8') if text is None else text
    parts = [top.rstrip('\n')]
    seen = {type_name}
    queue = _field_types(top, type_name.split('/')[0])
    while queue:
        dependency = queue.pop(0)
        if dependency in seen:
            continue
        seen.add(dependency)
        text = _msg_file(dependency, paths).read_text(encoding='utf-8')
        parts.append(f'{SEPARATOR}\nMSG: {dependency}\n{text.rstrip(chr(10))}')
        queue.extend(_field_types(text, dependency.split('/')[0]))
    return '\n'.join(parts) + '\n'


#: tf2_msgs/msg/TFMessage cannot be installed from the registries: its .msg text (tf2_msgs's
#: TFMessage.msg) and its ROS 2 Jazzy type hash (RIHS01, REP 2011) are carried here; the
#: recording test checks the hash against rosbags' computation of it.
TF_TYPE = 'tf2_msgs/msg/TFMessage'
TF_TEXT = 'geometry_msgs/TransformStamped[] transforms\n'
TF_TYPE_HASH = 'RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087'
#: std_msgs/msg/String's (the robot description has no publisher to ask): checked alike.
STRING_TYPE_HASH = 'RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18'


def tf_encoder():
    """Give a function: a TFMessage as a dict (field names as in the .msg) -> CDR bytes."""
    from mcap_ros2._dynamic import serialize_dynamic
    return serialize_dynamic(TF_TYPE, ros2msg_definition(TF_TYPE, text=TF_TEXT))[TF_TYPE]


def transform_message(stamp_ns: int, parent: str, child: str, x: float, y: float,
                      quaternion, z: float = 0.0) -> Dict:
    """Give a one-transform TFMessage as a dict (what tf_encoder takes)."""
    return {'transforms': [{
        'header': {'stamp': {'sec': stamp_ns // 1_000_000_000,
                             'nanosec': stamp_ns % 1_000_000_000}, 'frame_id': parent},
        'child_frame_id': child,
        'transform': {'translation': {'x': float(x), 'y': float(y), 'z': float(z)},
                      'rotation': {'x': float(quaternion.x), 'y': float(quaternion.y),
                                   'z': float(quaternion.z), 'w': float(quaternion.w)}}}]}


INFINITE_SEC, INFINITE_NSEC = divmod(2 ** 63 - 1, 10 ** 9)


def qos_dict(reliability: str, durability: str, depth: int, history: str = 'keep_last') -> Dict:
    """One offered QoS profile in rosbag2's version-9 form."""
    # rclcpp's infinite duration (INT64_MAX ns) as rosbag2 writes it: 9223372036 s 854775807 ns.
    infinite = {'sec': INFINITE_SEC, 'nsec': INFINITE_NSEC}
    return {'history': history, 'depth': depth, 'reliability': reliability,
            'durability': durability, 'deadline': dict(infinite), 'lifespan': dict(infinite),
            'liveliness': 'automatic', 'liveliness_lease_duration': dict(infinite),
            'avoid_ros_namespace_conventions': False}


@dataclass
class TopicRecord:
    """A topic being recorded."""

    name: str
    type_name: str
    type_hash: str
    offered_qos: List[Dict]
    channel_id: int = 0
    count: int = 0
    sequence: int = 0


@dataclass
class BagWriter:
    """Write a rosbag2-layout MCAP bag into folder ``path`` (it must not exist yet)."""

    path: Path
    chunk_size: int = 1024 * 1024
    topics: Dict[str, TopicRecord] = field(default_factory=dict)

    def __post_init__(self):
        self.path = Path(self.path)
        if self.path.exists():
            raise RecordingError(f'{self.path} exists already; choose a new bag folder (rosbag2 '
                                 'does not overwrite either)')
        try:
            self.path.mkdir(parents=True)
            self.file_path = self.path / f'{self.path.name}_0.mcap'
            self._stream = open(self.file_path, 'wb')
        except OSError as error:
            raise RecordingError(f'cannot create the bag {self.path}: {error.strerror}') from None
        self._writer = Writer(self._stream, chunk_size=self.chunk_size,
                              compression=CompressionType.ZSTD)
        self._guard(lambda: self._writer.start(profile='ros2', library='wmr_control'))
        self._schemas: Dict[str, int] = {}
        self.first_ns: Optional[int] = None
        self.last_ns: Optional[int] = None
        self.closed = False
        self._write_rosbag2_record()     # at open, as rosbag2 Jazzy's writer does
        self._guard(self.flush)  # the header is on disk: a full disk shows up now, not later

    def _guard(self, action):
        try:
            return action()
        except OSError as error:
            raise RecordingError(f'writing the bag {self.path} failed: {error.strerror}; the '
                                 'recording stops here') from None

    def add_topic(self, name: str, type_name: str, type_hash: str,
                  offered_qos: List[Dict], text: Optional[str] = None,
                  definition: Optional[str] = None) -> TopicRecord:
        """Register a topic (its schema once per type) before its first message.

        ``text``: the type's .msg text when its package is not installed (TFMessage);
        ``definition``: the complete ros2msg schema, as it is (a recovered bag's).
        """
        if type_name not in self._schemas:
            if definition is None:
                definition = ros2msg_definition(type_name, text=text)
            self._schemas[type_name] = self._guard(lambda: self._writer.register_schema(
                name=type_name, encoding='ros2msg', data=definition.encode('utf-8')))
        metadata = {'offered_qos_profiles': yaml.safe_dump(offered_qos, sort_keys=False),
                    'topic_type_hash': type_hash}
        channel_id = self._guard(lambda: self._writer.register_channel(
            topic=name, message_encoding='cdr', schema_id=self._schemas[type_name],
            metadata=metadata))
        record = TopicRecord(name, type_name, type_hash, offered_qos, channel_id)
        self.topics[name] = record
        return record

    def write(self, topic: TopicRecord, data: bytes, log_time_ns: int,
              publish_time_ns: int) -> None:
        """Store one serialized message."""
        self._guard(lambda: self._writer.add_message(
            channel_id=topic.channel_id, log_time=log_time_ns, data=data,
            publish_time=publish_time_ns, sequence=topic.sequence))
        topic.sequence += 1
        topic.count += 1
        if self.first_ns is None or log_time_ns < self.first_ns:
            self.first_ns = log_time_ns
        if self.last_ns is None or log_time_ns > self.last_ns:
            self.last_ns = log_time_ns

    def add_run_metadata(self, data: Dict[str, str]) -> None:
        """Add an MCAP metadata record about the run (what analyze needs beyond the topics)."""
        self.add_metadata(RUN_METADATA, data)

    def add_metadata(self, name: str, data: Dict[str, str]) -> None:
        """Add an MCAP metadata record (a recovered bag's are copied so)."""
        self._guard(lambda: self._writer.add_metadata(name, data))

    def _write_rosbag2_record(self) -> None:
        """Write the bag's metadata into the MCAP as rosbag2 Jazzy's MCAP storage does.

        Its update_metadata writes a record named rosbag2 holding only serialized_metadata,
        the bare BagMetadata map (no rosbag2_bagfile_information root, ros_distro inside),
        at open and again at close; read_metadata takes the last, version and all.
        """
        information = bag_information(self.file_path.name, list(self.topics.values()),
                                      self.first_ns, self.last_ns)
        self.add_metadata(ROSBAG2_METADATA, {
            'serialized_metadata': yaml.safe_dump(information, sort_keys=False)})

    def flush(self) -> None:
        """Close the current chunk and push it to the file."""
        self._guard(self._writer.flush)

    def close(self) -> None:
        """Write the summary and indexes, then metadata.yaml; safe to call twice."""
        if self.closed:
            return
        self.closed = True
        # Again at close: a lone .mcap still says what metadata.yaml says.
        self._write_rosbag2_record()
        self._guard(self._writer.finish)
        self._guard(self._stream.close)
        self._guard(lambda: write_metadata(self.path, self.file_path.name,
                                           list(self.topics.values()), self.first_ns,
                                           self.last_ns))


def write_metadata(folder: Path, file_name: str, topics: List[TopicRecord],
                   first_ns: Optional[int], last_ns: Optional[int]) -> None:
    """Write metadata.yaml in rosbag2's version 9 form."""
    (Path(folder) / 'metadata.yaml').write_text(
        metadata_text(file_name, topics, first_ns, last_ns), encoding='utf-8')


def metadata_text(file_name: str, topics: List[TopicRecord], first_ns: Optional[int],
                  last_ns: Optional[int]) -> str:
    """Give metadata.yaml's text as rosbag2 writes it (under rosbag2_bagfile_information)."""
    information = bag_information(file_name, topics, first_ns, last_ns)
    return yaml.safe_dump({'rosbag2_bagfile_information': information}, sort_keys=False)


def bag_information(file_name: str, topics: List[TopicRecord], first_ns: Optional[int],
                    last_ns: Optional[int]) -> Dict:
    """Give rosbag2's BagMetadata (version 9) of the bag as a map."""
    start = first_ns or 0
    duration = max(0, (last_ns or start) - start)
    count = sum(topic.count for topic in topics)
    information = {
        'version': 9,
        'storage_identifier': 'mcap',
        'duration': {'nanoseconds': duration},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': count,
        'topics_with_message_count': [
            {'topic_metadata': {'name': topic.name, 'type': topic.type_name,
                                'serialization_format': 'cdr',
                                'offered_qos_profiles': topic.offered_qos,
                                'type_description_hash': topic.type_hash},
             'message_count': topic.count} for topic in topics],
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': [file_name],
        'files': [{'path': file_name, 'starting_time': {'nanoseconds_since_epoch': start},
                   'duration': {'nanoseconds': duration}, 'message_count': count}],
        'custom_data': None,
        'ros_distro': 'jazzy',
    }
    return information


def mcap_file(bag: Path) -> Path:
    """Find the .mcap file of a bag folder (or take the file itself)."""
    bag = Path(bag)
    if bag.is_file():
        return bag
    files = sorted(bag.glob('*.mcap'))
    if not files:
        raise RecordingError(f'{bag}: no .mcap file in it; is it a bag folder?')
    return files[0]


#: What a damaged MCAP file raises while it is read: the mcap library's errors (a chunk
#: whose checksum fails among them), struct's on a cut record, zstd's on a damaged chunk,
#: the CDR decoder's (bad text, an index out of range), a length too large to allocate or
#: index with, and a seek to an offset before the file's start.
UNREADABLE_ERRORS = (McapError, ZstdError, struct.error, EOFError, ValueError, KeyError,
                     IndexError, OverflowError, MemoryError, OSError)

FOOTER_SIZE = 1 + 8 + 8 + 8 + 4     # opcode, length, summary_start, summary_offset_start, crc
MAGIC = b'\x89MCAP0\r\n'


def check_summary(stream: BinaryIO) -> None:
    """Raise McapError unless the file ends in its magic and a summary its CRC vouches for.

    The summary (schemas, channels, chunk indexes) is what a seeking reader trusts first, and
    the mcap library does not check its CRC; chunks it checks when asked (validate_crcs).
    A summary CRC of zero means the writer did not compute one.
    """
    size = stream.seek(0, os.SEEK_END)
    footer_at = size - len(MAGIC) - FOOTER_SIZE
    if footer_at < len(MAGIC):
        raise McapError(f'{size} bytes is too short for an MCAP file')
    stream.seek(footer_at)
    tail = stream.read(FOOTER_SIZE + len(MAGIC))
    if tail[FOOTER_SIZE:] != MAGIC or tail[0] != 0x02:
        raise McapError('the file does not end in a footer and the MCAP magic')
    summary_start, = struct.unpack_from('<Q', tail, 9)
    summary_crc, = struct.unpack_from('<I', tail, 25)
    if summary_start == 0 or summary_crc == 0:
        return
    if not len(MAGIC) <= summary_start <= footer_at:
        raise McapError(f'the footer points its summary to byte {summary_start} of {size}')
    stream.seek(summary_start)
    crc, remaining = 0, footer_at + 25 - summary_start     # up to the crc field itself
    while remaining:
        block = stream.read(min(remaining, 1 << 20))
        crc, remaining = zlib.crc32(block, crc), remaining - len(block)
    if crc != summary_crc:
        raise McapError('the summary section fails its CRC check')
    stream.seek(0)


@contextmanager
def reading(bag: Path) -> Iterator[McapReader]:
    """Read a bag's MCAP file; a damaged one raises RecordingError that says what to do.

    The reader decodes ROS 2 messages and checks the summary's and each chunk's CRC, so a
    damaged file is refused rather than decoded into wrong values. Errors the package raises
    on purpose inside the block pass unchanged; an OSError from opening the file passes too.
    """
    path = mcap_file(bag)
    with open(path, 'rb') as stream:
        try:
            check_summary(stream)
            yield make_reader(stream, validate_crcs=True, decoder_factories=[DecoderFactory()])
        except WmrError:
            raise
        except UNREADABLE_ERRORS as error:
            raise RecordingError(f'{path}: cannot be read ({error or type(error).__name__}); '
                                 'if the recording was killed, recover it first: '
                                 f'bag_recover {bag} {bag}_recovered') from None


def _readable_records(stream) -> Iterator:
    """Yield an MCAP stream's records up to the first that cannot be read.

    Only reading is forgiven here: a failure to write the new bag is the caller's error.
    """
    try:
        yield from StreamReader(stream, skip_magic=False).records
    except Exception:  # noqa: B902 - a truncated file ends in any kind of error
        return


def recover(source: Path, destination: Path) -> Dict[str, int]:
    """Copy every readable message of a bag cut short (no summary) into a complete bag.

    Its metadata records come too (the tracker's run record, which analyze reads; rosbag2's
    is written anew). Returns messages recovered per topic. Reading stops at the first
    damaged record.
    """
    source_file = mcap_file(source)
    if Path(destination).exists():
        raise RecordingError(f'{destination} exists already; choose a new bag folder')
    schemas: Dict[int, Schema] = {}
    channels: Dict[int, Channel] = {}
    writer: Optional[BagWriter] = None
    topics: Dict[int, TopicRecord] = {}
    counts: Dict[str, int] = {}
    kept: List[Metadata] = []         # the run's record and any other, rosbag2's apart
    try:
        with open(source_file, 'rb') as stream:
            for record in _readable_records(stream):
                if isinstance(record, Metadata) and record.name != ROSBAG2_METADATA:
                    kept.append(record)
                elif isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    if writer is None:
                        writer = BagWriter(Path(destination))
                    if record.channel_id not in topics:
                        channel = channels[record.channel_id]
                        schema = schemas[channel.schema_id]
                        topics[record.channel_id] = writer.add_topic(
                            channel.topic, schema.name,
                            channel.metadata.get('topic_type_hash', ''),
                            yaml.safe_load(channel.metadata.get('offered_qos_profiles',
                                                                '[]')) or [],
                            definition=schema.data.decode('utf-8'))
                    writer.write(topics[record.channel_id], record.data, record.log_time,
                                 record.publish_time)
                    topic = channels[record.channel_id].topic
                    counts[topic] = counts.get(topic, 0) + 1
    except OSError as error:
        raise RecordingError(f'cannot read {source_file}: {error.strerror}') from None
    if writer is None:
        raise RecordingError(f'{source_file}: no message could be read')
    for record in kept:
        writer.add_metadata(record.name, dict(record.metadata))
    writer.close()
    return counts


def read_summary(bag: Path) -> Dict[str, int]:
    """Message count per topic from a complete bag's summary (raises if it has none)."""
    try:
        with open(mcap_file(bag), 'rb') as stream:
            summary = make_reader(stream).get_summary()
    except McapError:
        summary = None  # the end of the file is not a summary: it was cut short
    if summary is None or summary.statistics is None:
        raise RecordingError(f'{bag}: the file has no summary (cut short?); run bag_recover')
    return {summary.channels[channel_id].topic: count
            for channel_id, count in summary.statistics.channel_message_counts.items()}


def recover_main(argv=None) -> int:
    """Entry point of `bag_recover SOURCE DESTINATION`: save what a killed recording holds."""
    import argparse
    parser = argparse.ArgumentParser(
        prog='bag_recover', description='Copy the readable messages of a bag that was cut '
        'short (recorder killed, power lost) into a new, complete bag folder.')
    parser.add_argument('source', help='the damaged bag folder or .mcap file')
    parser.add_argument('destination', help='the bag folder to create')
    args = parser.parse_args(argv)
    try:
        counts = recover(Path(args.source), Path(args.destination))
    except RecordingError as error:
        parser.exit(2, f'bag_recover: error: {error}\n')
    total = sum(counts.values())
    print(f'recovered {total} messages on {len(counts)} topics into {args.destination}')
    return 0
