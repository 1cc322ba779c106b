#!/usr/bin/python3
"""Writes the committed seed corpus of the fuzz harnesses (test/fuzz/corpus/<harness>/).

The binary seeds follow the byte layouts the harnesses read (fuzz_ros_image.cpp,
fuzz_pipeline.cpp, fuzz_payload.cpp); the text seeds are node maps and camera YAMLs as users
write them. Run it again after changing a layout: python3 test/fuzz/make_seeds.py
"""
import os
import random
import struct

HERE = os.path.dirname(os.path.abspath(__file__))
CORPUS = os.path.join(HERE, 'corpus')


def write(harness, name, data):
    directory = os.path.join(CORPUS, harness)
    os.makedirs(directory, exist_ok=True)
    if isinstance(data, str):
        data = data.encode()
    assert len(data) <= 100 * 1024, (harness, name, len(data))
    with open(os.path.join(directory, name), 'wb') as out:
        out.write(data)


def node_maps():
    with open(os.path.join(HERE, '..', 'data', 'small_nodes.yaml')) as f:
        write('fuzz_node_map', 'small_nodes.yaml', f.read())
    write('fuzz_node_map', 'mixed_styles.yaml',
          'frame_id: map\nfloor_height: 0.25\nnode_model:\n  sticker_size: 0.12\n  id_digits: 5\nnodes:\n'
          '  - {id: 101, x: 1.500, y: 3.000, yaw: 0.0}\n  - {id: 102, x: 3.000, y: 3.000, yaw: 1.5708}\n'
          '  - id: 7\n    x: -2\n    y: 0.5\n    yaw: -3.1\n')
    write('fuzz_node_map', 'full_model.yaml',
          'frame_id: warehouse\nfloor_height: -0.5\nnode_model:\n  sticker_size: 0.100\n  cell_pitch: 0.030\n'
          '  cell_size: 0.015\n  code_modules: 12\n  id_digits: 9\nnodes:\n'
          '  - {id: 123456789, x: 1.5, y: 3.0, yaw: 0.0}  # a comment\n  - {yaw: 1e-3,x: 2 , id: 0, y: -4}\n')
    write('fuzz_node_map', 'flow_document.yaml',
          '{frame_id: map, node_model: {id_digits: 3}, nodes: [{id: 1, x: 0, y: 0, yaw: 0}, '
          '{id: 999, x: "2.5", y: 1, yaw: 3}]}\n')
    write('fuzz_node_map', 'later_key.yaml', 'nodes:\n  - {id: 1, x: 0, y: 0, yaw: 0}\nframe_id: odd_order\n')
    rng = random.Random(3)
    lines = ['frame_id: map', 'nodes:']
    for i in range(60):
        lines.append('  - {id: %d, x: %.4f, y: %.4f, yaw: %.6f}' % (i * 7 + 3, rng.uniform(-50, 50),
                                                                   rng.uniform(-50, 50), rng.uniform(-3, 3)))
    write('fuzz_node_map', 'sixty_nodes.yaml', '\n'.join(lines) + '\n')


def camera(width, height, f, cx, cy, model='plumb_bob', d=(-0.08, 0.06, 0.0004, -0.0003, 0.0), name='down_camera'):
    d = list(d)
    return ('image_width: %d\nimage_height: %d\ncamera_name: %s\n'
            'camera_matrix:\n  rows: 3\n  cols: 3\n  data: [%r, 0, %r, 0, %r, %r, 0, 0, 1]\n'
            'distortion_model: %s\ndistortion_coefficients:\n  rows: 1\n  cols: %d\n  data: [%s]\n'
            'rectification_matrix:\n  rows: 3\n  cols: 3\n  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]\n'
            'projection_matrix:\n  rows: 3\n  cols: 4\n  data: [%r, 0, %r, 0, 0, %r, %r, 0, 0, 0, 1, 0]\n'
            % (width, height, name, f, cx, f, cy, model, len(d), ', '.join(repr(v) for v in d), f, cx, f, cy))


def camera_yamls():
    write('fuzz_camera_yaml', 'reference.yaml', camera(1280, 1024, 2400.0, 641.2, 509.8))
    write('fuzz_camera_yaml', 'hd.yaml', camera(1920, 1080, 1800.0, 960.0, 540.0, d=(0, 0, 0, 0, 0)))
    write('fuzz_camera_yaml', 'rational.yaml',
          camera(640, 512, 500.0, 320.5, 256.5, 'rational_polynomial',
                 (-0.1, 0.08, 0.0004, -0.0003, 0.01, 0.02, -0.01, 0.005)))
    write('fuzz_camera_yaml', 'flow.yaml',
          '{image_width: 320, image_height: 256, camera_matrix: {data: [600, 0, 160, 0, 601, 127, 0, 0, 1]}, '
          'distortion_coefficients: {data: [0, 0, 0, 0, 0]}}\n')
    write('fuzz_camera_yaml', 'zero.yaml', camera(1280, 1024, 0.0, 0.0, 0.0))


def payloads():
    write('fuzz_payload', 'spec', b'\x00000011\n123458\n042423')
    write('fuzz_payload', 'map', b'\x02123451\n123452\n123453\n999998')
    write('fuzz_payload', 'disagree', b'\x02123451\n000421\n000421\n123459\n12a451')
    write('fuzz_payload', 'digits', b'\x03\x09' + b'1234567891\n0000000018')
    write('fuzz_payload', 'bytes', b'\x01\xff\x00\x01\x02\n\xff\xfe\n')


def ros_image(encoding, flags, width, height, pad, info_flags=0, d=(), k=(120, 32, 24, 128), r_mode=0,
              delta=None, pixels=b''):
    out = bytes([encoding, flags, width, height])
    out += bytes([pad])
    if delta is not None:
        out += struct.pack('b', delta)
    out += bytes([info_flags, len(d)])
    out += bytes((int(v * 200) & 0xff) for v in d)
    f, cx, cy, fy = k
    out += struct.pack('<HHBH', f - 1, cx, fy, cy)[:7]
    out += bytes([r_mode])
    return out + pixels


def ros_images():
    rng = random.Random(5)
    noise = bytes(rng.randrange(256) for _ in range(512))
    write('fuzz_ros_image', 'mono8', ros_image(0, 0, 64, 48, 0, d=(-0.08, 0.06, 0, 0, 0), pixels=noise))
    write('fuzz_ros_image', 'mono16_12bit', ros_image(1, 0, 40, 30, 0, pixels=bytes([0xff, 0x0f, 0x00, 0x08]) * 8))
    write('fuzz_ros_image', 'bgr8_padded', ros_image(2, 0, 41, 20, 1, pixels=noise))
    write('fuzz_ros_image', 'rgba8', ros_image(5, 0, 33, 17, 0, info_flags=4, d=(0.1,) * 8, pixels=noise))
    write('fuzz_ros_image', 'mono16_odd_step', ros_image(1, 0, 20, 10, 1, pixels=noise))
    write('fuzz_ros_image', 'short_buffer', ros_image(0, 16, 30, 30, 0, delta=-1, pixels=noise))
    write('fuzz_ros_image', 'bayer', ros_image(6, 0, 16, 16, 0, pixels=noise))
    # 20000 x 20000 header (huge width and height fields) over a tiny buffer.
    huge = bytes([1, 3]) + struct.pack('<II', 20000, 20000) + bytes([0, 0, 0]) + noise[:32]
    write('fuzz_ros_image', 'huge_header', huge)


def pipeline(mode, floor, noise, node, cx, cy, size, angle, moves, blur, rest=b''):
    out = bytes([mode, floor, noise, node]) + struct.pack('<HH', cx, cy) + bytes([size, angle])
    out += bytes(moves) + bytes([blur])
    return out + rest


def pipelines():
    rng = random.Random(9)
    noise = bytes(rng.randrange(256) for _ in range(2048))
    flat = [32] * 8
    # A node of id 12345 near the middle, 120 px across, slightly turned: the detector, grid and
    # (sometimes) codes run.
    write('fuzz_pipeline', 'node_centre', pipeline(0, 90, 20, 1, 200, 168, 100, 10, flat, 0, noise))
    write('fuzz_pipeline', 'node_tilted', pipeline(0, 70, 30, 3, 150, 130, 140, 200,
                                                    [40, 32, 25, 32, 32, 40, 32, 20], 1, noise))
    write('fuzz_pipeline', 'node_literal', pipeline(2, 100, 10, 5, 220, 150, 90, 60, flat, 0, noise))
    write('fuzz_pipeline', 'without_grid', pipeline(1, 80, 40, 7, 180, 160, 110, 128, flat, 2, noise))
    write('fuzz_pipeline', 'border', pipeline(8, 90, 20, 1, 40, 40, 160, 0, flat, 0, noise))
    # Large and sharp: the codes decode and name the node.
    write('fuzz_pipeline', 'node_large', pipeline(0, 90, 4, 1, 160, 128, 170, 20, flat, 0, noise))
    write('fuzz_pipeline', 'node_large_turned', pipeline(1, 60, 4, 3, 160, 128, 160, 100, flat, 0, noise))
    write('fuzz_pipeline', 'noise_only', pipeline(0, 128, 255, 0, 0, 0, 0, 0, flat, 0, noise))
    wrong = bytes([6, 200, 100]) + pipeline(0, 90, 20, 1, 100, 50, 60, 0, flat, 0, noise)[1:]
    write('fuzz_pipeline', 'wrong_size', wrong)
    stages = pipeline(7, 90, 20, 1, 200, 168, 100, 10, flat, 0)
    stages += struct.pack('<HHHH', 130, 98, 140, 140) + struct.pack('<H', 120) + bytes([10, 10, 50, 1, 0])
    write('fuzz_pipeline', 'stages', stages + noise[:256])
    # Bit 7 of the mode: the region's rectangle as four raw uint32 (what roiFromMsg makes of a message).
    raw = bytes([0x87]) + stages[1:] + struct.pack('<HHHH', 130, 98, 140, 140)
    raw += struct.pack('<IIII', 0xFFFFFFF0, 90, 0x7FFFFFFF, 100) + struct.pack('<H', 120) + bytes([10, 10, 50, 1, 0])
    write('fuzz_pipeline', 'stages_raw_rect', raw + noise[:256])


if __name__ == '__main__':
    node_maps()
    camera_yamls()
    payloads()
    ros_images()
    pipelines()
