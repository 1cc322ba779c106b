{frame_id: map, node_model: {id_digits: 3}, nodes: [{id: 1, x: 0, y: 0, yaw: 0}, {id: 999, x: "2.5", y: 1, yaw: 3}]}
