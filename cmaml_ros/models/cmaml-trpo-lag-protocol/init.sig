{
 "format": "cmaml-ros-checkpoint-signature",
 "key_id": "759fda2c6776bca4",
 "sha256": {
  "init.json": "00f3555e6e8224cc6453d4f875749e22bc66d7093da0dfc7eaa56d3ff04cfdf0",
  "init.safetensors": "5872fc85a78fa80506522091913d3001ebbfd33bfce1c2bd5d1cff0233683394"
 },
 "signature": "DZpig9evKa0YjOXBSZPl/fkibsyapGgSPh5hYSTDa711B5fXZdGBVCOq8zVuBYbfgkFo7CiD/3nLOaLuLhI7Ag==",
 "version": 1
}
