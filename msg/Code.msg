# One DataMatrix payload read in a frame, validated (part of CodeReading).
string payload
bool accepted
string refusal          # why refused: format, cell_index, unknown_id, disagreement, geometry; empty when accepted
int64 node_id           # parsed id, -1 when the format is wrong
int32 cell              # parsed cell index, -1 when the format is wrong
float32[8] corners      # u0 v0 .. u3 v3, raw pixels: [0] corner of the finder L, [1] end of its bottom arm,
                        # [2] the opposite corner, [3] end of its left arm
bool matched            # not decoded: a cell of the map node whose codes CodeReader's matcher found to explain the
                        # pixels (codes too small to decode; code_reader/match_*), checked like a decoded one
