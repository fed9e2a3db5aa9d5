"""A Foxglove WebSocket client, as the app is one: connect, see the channels, subscribe.

Shared by bench_viewer and test_viewer (the live view's tests and benchmark connect alike).
"""

import asyncio
import json
import time
from typing import Dict, Iterable, Optional, Tuple

import websockets

# The Foxglove app offers both; the SDK answers with the newer.
SUBPROTOCOLS = ['foxglove.sdk.v1', 'foxglove.websocket.v1']


async def connect(port: int, timeout_s: float = 20.0):
    """Connect to ws://127.0.0.1:PORT, retrying (bounded) until the server listens."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return await websockets.connect(f'ws://127.0.0.1:{port}',
                                            subprotocols=SUBPROTOCOLS, max_size=None)
        except OSError:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.05)


async def subscribe_all(socket_, topics: Optional[Iterable[str]] = None,
                        timeout_s: float = 10.0) -> Tuple[Dict[int, Dict], Dict]:
    """Wait for the channels of ``topics`` (or any) to be advertised; subscribe to them all.

    Gives ({channel id: channel as advertised}, the server's serverInfo message).
    """
    wanted = set(topics) if topics is not None else None
    channels: Dict[int, Dict] = {}
    server: Dict = {}

    def missing() -> bool:
        seen = {channel['topic'] for channel in channels.values()}
        return not channels if wanted is None else bool(wanted - seen)
    while missing():
        text = await asyncio.wait_for(socket_.recv(), timeout_s)
        if not isinstance(text, str):
            continue
        message = json.loads(text)
        if message.get('op') == 'serverInfo':
            server.update(message)
        elif message.get('op') == 'advertise':
            for channel in message['channels']:
                channels[channel['id']] = channel
    await socket_.send(json.dumps({'op': 'subscribe', 'subscriptions': [
        {'id': channel_id, 'channelId': channel_id} for channel_id in channels]}))
    return channels, server
