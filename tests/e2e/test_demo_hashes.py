"""Byte-identical behaviour: the tiny demo (the end-to-end test's configuration) and a small capture
make the same bytes as on the commit the hashes were recorded on (3641074, before the module splits
of issue 18; the learned features' three re-recorded on 2026-12-24 for the shipped model 4, whose
patterns, and so the capture's bytes, are model 3's). A refactor must not move them; a change meant to change outputs re-records them
(``python tests/e2e/pinned_runs.py record``) and says why in its commit.

What is hashed (``pinned_runs.py``, which also says why the runs are pinned): per method the point
cloud ``points.ply`` and ``metrics.json`` without its absolute paths and its ``made_from`` record
(paths and file modification times); the report's quality line; every photo, mask and
ground-truth file of the capture and its photos' exposures. Not hashed: timings (``demo.json``,
``report.md``'s text), pictures, and the other records that name the run's folder.
"""

import pytest
from pinned_runs import capture_hashes, demo_hashes

DEMO = {
    "albedo-normal/points.ply": "57ab3693af202b102fcad45e7edc525c114ab04a80933a5d6059c69c8fd49a43",
    "albedo-normal/metrics.json": "7be37e306b782733a07b7dff76631a3a62be03c473cfe8888406a1da70ea8d43",
    "features/points.ply": "0f15e67caf997fdb127019d41c83df7f45cdd9ea4fbafb6e6125c7a2b3a1acd3",
    "features/metrics.json": "17479f99ba89b956de6f2d689c8298e62509a05625936b702d50033c350dc8d1",
    "fullon/points.ply": "fafa6a8ad47ae1bf79f9c3814e23190b53b75ea1fa58b2aa504e0a7b7f83158b",
    "fullon/metrics.json": "30569e0c6714cafe9a4e9c2e66ed437d258d01a44ef768a8131705903f23730f",
    "quality": "9718b25c6033388aff533dec850c5a6c06ca09650f6bee04a2110bd3175e8926",
}

CAPTURE = {
    "gt/mesh.ply": "35cbe1d388f516bba4c396c09cc58f75d8eabbf8082f332b8a4004c3b275c154",
    "gt/samples.ply": "108e8ea5db571306da462dd242f5a07f4dae654cb8fbdddae7218fa48db1d56f",
    "gt/views/00/depth.npy": "9b005df33db0566d0bed38b3aa216864b86a6cfc6a421b1d3a0eff0fc104b177",
    "gt/views/00/mask.npy": "75a0950e41d3adc1821734ce01d4934cbfb801f9173712750cd2def5534f4cd4",
    "gt/views/00/normal.npy": "1feefb90cb0d2cb1e023723a8e9cea1e94e54654f1f3ab60d6cee0359b05e7da",
    "gt/views/01/depth.npy": "3ada3b46ac15c2eb344e93b208298308d084381ad494e95edb0fb87db59e944f",
    "gt/views/01/mask.npy": "4a7941e77fb29425167a43a39ebd8b02956f280cd441642ce9ab7c8458071014",
    "gt/views/01/normal.npy": "a4e59a006acf32cbc453dbe56c4a5e0e9c2fae4fcc0616760f94e59e0ec24ed6",
    "views/00/face_+x.tif": "67b9b530421e0fdbf1b808d2bef137757756f48faee56c790b48c8ea19bb29a6",
    "views/00/face_+y.tif": "7bdf7071c008f8ddbcb0bf8109a257255ead4e3899b60dcf6cc5671964038f66",
    "views/00/face_+z.tif": "5c27cfd25b70040de1ce2668b2e37164b41924a68e8d0fd8217d429af436cbdf",
    "views/00/face_-x.tif": "ff8c4c566c0e6a72b9bfc7dcb2f261926db1f9816391c39e4c8ca05651d0fc21",
    "views/00/face_-y.tif": "3676c00e115a32865615652f2055b71201c1338fb33908c834289feb0d94edf8",
    "views/00/face_-z.tif": "c13b2137f14a24cb37385ad955a4103a159db995e8f8cb0e7e4540f0a49ca2ce",
    "views/00/fullon.tif": "f7e260e6a57a34af155ba5748573cc39988974effda263078bf9d2ff7de58184",
    "views/00/mask.png": "42c908b6c052d390323ae171d7dd86bf492570ee8dc279cc4247883fde110d7c",
    "views/00/pattern_00_neg.tif": "30693470eec336287b57e7db574273c1ed3a355c0895bf5e390b90df73c53cce",
    "views/00/pattern_00_pos.tif": "0099a7734aa2b9ca8a8e5099fbaf4a567f5c2ce7f4145582024f101487abe6de",
    "views/00/pattern_01_neg.tif": "8a3f734bfeb86722b69756b277d6c927f810bb9b1b55eb342c678e75fb725feb",
    "views/00/pattern_01_pos.tif": "dd380816e7cb58aea8c4b3c53bcd5ec89d000b58647478ed326bd65c15f7ba48",
    "views/00/pattern_02_neg.tif": "d3c1def53d22dd324ea4de3a9b300e31428b2fa631675c11f1edc10e36edd629",
    "views/00/pattern_02_pos.tif": "1e9e27d886950489c8cb5214fc3bb4f131ad9c2c894b148a44c48aabce8cf1a6",
    "views/00/pattern_03_neg.tif": "d9e8c16425c215f1b6100c1345c17ddecd22c7a34565cedbc3431a7a16463015",
    "views/00/pattern_03_pos.tif": "50f49c10aba145342515d943f500491abc2ff594453e2cd63e8a01721a2d817c",
    "views/00/pattern_04_neg.tif": "8e850a7608a66abe3475eea925c00aa102b7f56a9855d213f207ddebe8a9a50d",
    "views/00/pattern_04_pos.tif": "eb355cac966660c1393029a513144906a2bfc3f44b5d4fa4e8fed51b0aebbec1",
    "views/00/pattern_05_neg.tif": "962d8f5f3c20b6a1372a3afcba1623f4e5c8a3e4944ae79a483731129ff83395",
    "views/00/pattern_05_pos.tif": "b954515695bd0193f0ddf020cbe36e387107c8fa58b06531611da782f1f955f8",
    "views/00/pattern_06_neg.tif": "2327b9b2ff2eb5c0b77edc125c0120a228d5b68773ef76b6ee5ed601e4f91624",
    "views/00/pattern_06_pos.tif": "152f859fda9dc45002de7ed1ef454b2702390e98e76fabf9aceda802ddbd7554",
    "views/00/pattern_07_neg.tif": "1c47966f9bf297c9478819cb88680cd1d2d5940e4040ddf5caf5cf1fc2072fde",
    "views/00/pattern_07_pos.tif": "8fc859bbce440fb9d5f75d9ab39ebff6420e88dbaffa6bc0283428d2eb1bbcfc",
    "views/01/face_+x.tif": "95b4db3140dadfb780335f5c16b3295154b17d21aec2ffcd112df25379489c05",
    "views/01/face_+y.tif": "3efe0ac5ccd8fee6aa94e708cc8ec05c2c44b7907265c2410345212d2da36398",
    "views/01/face_+z.tif": "5652b314b23c4e09abfff4b55b23f2b653c6e2398473b1da0aeaab5c85870d3b",
    "views/01/face_-x.tif": "28216180c69ccadf225d39a5a083a2513464a90bfc7fee78ba96a2dec350a3d7",
    "views/01/face_-y.tif": "ae9fd66ccbee2927f3816c50fd6c9f292b653611efe419e0f2f98448cd692d4f",
    "views/01/face_-z.tif": "7a4599ddb6cea64dcd5bdc3c983ddd1a764746669b3f6c73a54acfcad3a321a7",
    "views/01/fullon.tif": "b30d4d90aaf3cfaa1e9e6ecd9c58817b11c715b1b6c0fcd319421a682976713c",
    "views/01/mask.png": "e5337b2b072a821573ecf84a7f95d1389fcc8fa39e9a7ddf9c163cf8808ea31b",
    "views/01/pattern_00_neg.tif": "844819350dad45d1dede7449d40d581b472a5e1210f1772572c9a2d6c7ff21cb",
    "views/01/pattern_00_pos.tif": "77bea506f3c973d6ac05adf47f28fcaa34806a39cf91fb8d41340b0d49a3aa51",
    "views/01/pattern_01_neg.tif": "5feb4340b94bf550bee566557740ef3586dda9e8232a8c954f149e3b84f517ae",
    "views/01/pattern_01_pos.tif": "4a7f06af423d4d7c7849161b4e03b75e870ee3e29e2b102218e9184223f267b6",
    "views/01/pattern_02_neg.tif": "71bdb1112399c3ea2f63d2a57d4bee145c92be555df8358ad812e2ebf3fdf75c",
    "views/01/pattern_02_pos.tif": "046f3cee8a22886edb9184372813fcbebc26bd4d750a287da6bd0bf2af1cdd71",
    "views/01/pattern_03_neg.tif": "9d7d879fd6a9a4cd4fbaca726adaefccc37a1ebbe10ef8dfcc20e293627ada36",
    "views/01/pattern_03_pos.tif": "088e6313bafaabaa51abeeaea01ba2cba78ff7344ce6ccb4c9f335f0afd2fb11",
    "views/01/pattern_04_neg.tif": "c8acec6d943f7f922dd4fe8f6ac5e3ed227a8c6ceb6b596fb9e2fdd9b4d82991",
    "views/01/pattern_04_pos.tif": "9bedb07f586fafbf7af23ddf6c9e7c48add611576cbb45cb1287e840c1fd5cd0",
    "views/01/pattern_05_neg.tif": "a24517a1745653e048bab1ca0aaf25d6a6c246e4023d10a296afcecb0695b434",
    "views/01/pattern_05_pos.tif": "6fca12070659a7571d067f27492422a8df9717d99554e41f968befbd64e30a33",
    "views/01/pattern_06_neg.tif": "aaac470fc74fdf06b6afcc0921993f45abc088cf5a7912953aafb57d2a8bd037",
    "views/01/pattern_06_pos.tif": "8f3fe492347217c57716963371d378176575487a4377e495d41bfb2137f89410",
    "views/01/pattern_07_neg.tif": "70a339e4320e33f6c554c4b3bc9697988f0e9b47f77e5079c9564c654fe6aff1",
    "views/01/pattern_07_pos.tif": "f0dfb946f41467dc370271ebd96e8836df34504bc50938cce7dbdfcf772381a2",
    "capture.json photos": "a715c8d4600ea1f2ae398ad723fc80c55d43417b8113e27287131747d0386b22",
}


def _differences(got: dict, want: dict) -> list[str]:
    return [f"{k}: {got.get(k)} (recorded {want.get(k)})" for k in sorted(set(got) | set(want)) if got.get(k) != want.get(k)]


@pytest.mark.slow
def test_the_tiny_demo_makes_the_recorded_bytes(tiny_demo):
    out, _ = tiny_demo
    assert not _differences(demo_hashes(out), DEMO)


@pytest.mark.slow
def test_the_small_capture_makes_the_recorded_bytes(small_capture_pinned):
    assert not _differences(capture_hashes(small_capture_pinned), CAPTURE)
